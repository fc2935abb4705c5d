//! The SMPL forward pass on the procedural body (SMPL `.npz` layout), against the skeleton's
//! own geometry and an independent numpy implementation (tools/smpl_reference.py), and
//! against the `smplx` package when it is installed.

use crate::common;

use std::process::Command;

use hmdkit::body::smpl::{NUM_JOINTS, SmplModel};
use hmdkit::synth::body::{BodyOptions, procedural_body, rest_joint, t_pose};
use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};

fn random_cases(n: usize, seed: u64) -> Vec<(Vec<Vector3<f64>>, Vec<f64>)> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let pose = (0..NUM_JOINTS)
                .map(|_| {
                    Vector3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                    )
                })
                .collect();
            let betas = (0..10).map(|_| rng.random_range(-2.0..2.0)).collect();
            (pose, betas)
        })
        .collect()
}

#[test]
fn t_pose_is_the_template_and_the_npz_reads_back() {
    let m = procedural_body(&BodyOptions::default());
    let t = common::tmp();
    let p = t.path().join("body.npz");
    m.save(&p).unwrap();
    let back = SmplModel::load(&p).unwrap();
    assert_eq!(back.v_template, m.v_template);
    assert_eq!(back.faces, m.faces);
    assert_eq!(back.parents, m.parents);
    let posed = back.forward(&t_pose(), &[]).unwrap();
    for (v, t) in posed.vertices.iter().zip(&m.v_template) {
        assert!((v.coords - t).norm() < 1e-12);
    }
    for k in 0..NUM_JOINTS {
        assert!(
            (posed.joints[k] - rest_joint(k)).norm() < 1e-12,
            "joint {k}"
        );
    }
}

#[test]
fn bending_the_right_elbow_moves_the_forearm_rigidly_and_nothing_else() {
    let m = procedural_body(&BodyOptions::default());
    let mut pose = t_pose();
    let w = Vector3::new(0.0, 0.0, 1.2);
    pose[19] = w;
    let posed = m.forward(&pose, &[]).unwrap();
    let elbow = rest_joint(19);
    let r = Rotation3::from_scaled_axis(w);
    let parts = m.parts_by_weights();
    let below = [19, 21, 23];
    for (v, (p, t)) in posed.vertices.iter().zip(&m.v_template).enumerate() {
        let want = if below.contains(&parts[v]) {
            elbow.coords + r * (t - elbow.coords)
        } else {
            *t
        };
        assert!(
            (p.coords - want).norm() < 1e-12,
            "vertex {v} of part {}",
            parts[v]
        );
    }
}

#[test]
fn lbs_matches_an_independent_numpy_implementation_and_smplx() {
    let have = |m: &str| {
        Command::new("python3")
            .args(["-c", &format!("import {m}")])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !have("numpy") {
        eprintln!("\n*** SKIPPED: python3 with numpy not found; this cross-check needs it ***\n");
        return;
    }
    let m = procedural_body(&BodyOptions {
        posedir_sigma: 0.002,
        ..Default::default()
    });
    let t = common::tmp();
    let model = t.path().join("body.npz");
    m.save(&model).unwrap();
    let cases = random_cases(4, 9);
    let json: Vec<serde_json::Value> = cases
        .iter()
        .map(|(p, b)| {
            serde_json::json!({"pose": p.iter().map(|w| [w.x, w.y, w.z]).collect::<Vec<_>>(), "betas": b})
        })
        .collect();
    std::fs::write(
        t.path().join("cases.json"),
        serde_json::to_string(&json).unwrap(),
    )
    .unwrap();
    let script = common::root().join("tools/smpl_reference.py");
    let mut engines = vec![("numpy", vec![])];
    if have("smplx") && have("torch") {
        engines.push(("smplx", vec!["--smplx"]));
    } else {
        eprintln!("\n*** NOTE: smplx/torch not installed; cross-checked against numpy only ***\n");
    }
    for (name, extra) in engines {
        let out = t.path().join(format!("{name}.json"));
        let status = Command::new("python3")
            .arg(&script)
            .arg(&model)
            .arg(t.path().join("cases.json"))
            .arg(&out)
            .args(&extra)
            .status()
            .unwrap();
        assert!(status.success(), "{name} reference failed");
        let r: Vec<serde_json::Value> =
            serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        let mut worst: f64 = 0.0;
        for ((pose, betas), want) in cases.iter().zip(&r) {
            let got = m.forward(pose, betas).unwrap();
            for (key, pts) in [("vertices", &got.vertices), ("joints", &got.joints)] {
                let w = want[key].as_array().unwrap();
                assert_eq!(w.len(), pts.len());
                for (p, q) in pts.iter().zip(w) {
                    let q: Vec<f64> = q
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|x| x.as_f64().unwrap())
                        .collect();
                    worst = worst.max((p.coords - Vector3::new(q[0], q[1], q[2])).norm());
                }
            }
        }
        eprintln!(
            "Rust LBS vs {name}: worst {worst:.2e} m over {} random poses and shapes",
            cases.len()
        );
        assert!(worst <= 1e-5, "{name}: {worst} m");
    }
}

#[test]
fn model_files_with_wrong_shapes_or_nan_are_named() {
    let m = procedural_body(&BodyOptions::default());
    let t = common::tmp();
    let p = t.path().join("bad.npz");
    // posedirs with 10 instead of 207 directions.
    let nv = m.vertex_count();
    hmdkit::body::npz::NpzOut::default()
        .f64(
            "v_template",
            &[nv, 3],
            m.v_template.iter().flat_map(|v| [v.x, v.y, v.z]).collect(),
        )
        .f64("shapedirs", &[nv, 3, m.num_betas], m.shapedirs.clone())
        .f64("posedirs", &[nv, 3, 10], vec![0.0; nv * 30])
        .write(&p)
        .unwrap();
    let e = format!("{:#}", SmplModel::load(&p).unwrap_err());
    assert!(
        e.contains("bad.npz") && e.contains("posedirs") && e.contains("207"),
        "{e}"
    );
    let mut nan = m.clone();
    nan.v_template[5].x = f64::NAN;
    nan.save(&p).unwrap();
    let e = format!("{:#}", SmplModel::load(&p).unwrap_err());
    assert!(
        e.contains("bad.npz") && e.contains("v_template") && e.contains("NaN"),
        "{e}"
    );
    let e = format!("{:#}", m.forward(&t_pose()[..23], &[]).unwrap_err());
    assert!(e.contains("24 axis-angle"), "{e}");
}
