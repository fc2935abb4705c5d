//! `hmdkit gt` on a synthetic sequence: exact joints and pixels, shards, resume, bad input.

use crate::common;

use std::path::Path;

use hmdkit::body::skeleton::smpl24;
use hmdkit::camera::CameraModel;
use hmdkit::gt::sequence::{FrameGt, Sequence};
use hmdkit::synth::body::{BodyOptions, headset_view, procedural_body};
use hmdkit::synth::sequence::{SHAPE, body_at, write_sequence};

pub(crate) fn camera_arg() -> String {
    common::root()
        .join("fixtures/cameras/eventego3d-intrinsics.json")
        .display()
        .to_string()
}

pub(crate) fn gt_args<'a>(cam: &'a str, out: &'a str) -> Vec<&'a str> {
    vec![
        "gt",
        "run",
        "--quiet",
        "--trajectory",
        "trajectory.csv",
        "--camera",
        cam,
        "--smpl-model",
        "model.npz",
        "--smpl",
        "smpl",
        "--out",
        out,
    ]
}

/// The body of frame `k` of the sequence in `root`, posed in the world from its `smpl/` file.
pub(crate) fn world_body(
    model: &hmdkit::body::smpl::SmplModel,
    root: &Path,
    k: usize,
) -> hmdkit::body::smpl::Posed {
    let s =
        hmdkit::body::easymocap::read_smpl(&root.join(format!("smpl/{k:06}.json")), None).unwrap();
    let mut posed = model.forward(&s.pose24().unwrap(), &s.betas()).unwrap();
    hmdkit::body::smpl::apply_rh_th(&mut posed, &s.rh().unwrap(), &s.th().unwrap());
    posed
}

/// A synthetic sequence of `frames` frames (those in `no_pose` without `M_WE`) in a fresh
/// folder, run through `hmdkit gt run` into `out`; the folder and the camera argument.
pub(crate) fn ground_truth_of_sequence(
    frames: usize,
    no_pose: &[usize],
    out: &str,
) -> (tempfile::TempDir, String) {
    let t = common::tmp();
    write_sequence(t.path(), frames, no_pose).unwrap();
    let cam = camera_arg();
    common::hmdkit_ok_in(t.path(), &gt_args(&cam, out));
    (t, cam)
}

/// `hmdkit gt ee3d` of `root/gt` with `root/trajectory.csv` into `root/EE3D/<name>`, plus
/// `extra`; its stdout.
pub(crate) fn gt_ee3d(root: &Path, name: &str, extra: &[&str]) -> String {
    let mut a = vec![
        "gt",
        "ee3d",
        "--gt",
        "gt",
        "--trajectory",
        "trajectory.csv",
        "--out",
        "EE3D",
        "--name",
        name,
    ];
    a.extend_from_slice(extra);
    common::hmdkit_ok_in(root, &a)
}

pub(crate) fn sequence(dir: &Path) -> Sequence {
    serde_json::from_str(&std::fs::read_to_string(dir.join("sequence.json")).unwrap()).unwrap()
}

#[test]
fn joints_are_exact_pixels_follow_the_model_and_no_pose_frames_are_flagged() {
    let (t, _) = ground_truth_of_sequence(12, &[4], "gt");
    let root = t.path();
    let seq = sequence(&root.join("gt"));
    assert_eq!(seq.frames.len(), 12);
    assert_eq!(seq.joints[0], "head");
    let camera = common::headset();
    let model = procedural_body(&BodyOptions::default());
    let map = smpl24();
    let (mut worst_m, mut worst_px): (f64, f64) = (0.0, 0.0);
    for (k, f) in seq.frames.iter().enumerate() {
        if k == 4 {
            assert_eq!(f.status, "no_pose");
            assert!(f.valid.iter().all(|v| !v) && f.j3d.iter().all(Option::is_none));
            assert!(!root.join("gt/masks/000004.png").exists());
            continue;
        }
        assert_eq!(f.status, "ok");
        // Independent of the world detour: the body frame straight into the camera.
        let (pose, _, _) = body_at(k);
        let posed = model.forward(&pose, &SHAPE).unwrap();
        for (j, src) in map.sources.iter().enumerate() {
            let hmdkit::body::skeleton::Source::Joint(s) = src else {
                unreachable!()
            };
            let want = headset_view() * posed.joints[*s];
            let got = f.j3d[j].unwrap();
            worst_m = worst_m.max((want.coords - nalgebra::Vector3::from(got)).norm());
            if let Some(px) = f.j2d[j] {
                let p = camera.project(&nalgebra::Vector3::from(got)).unwrap();
                worst_px = worst_px.max((p - nalgebra::Point2::new(px[0], px[1])).norm());
            }
        }
        assert!(root.join(format!("gt/masks/{k:06}.png")).is_file());
    }
    eprintln!("joints vs direct composition: {worst_m:.2e} m; pixels vs model {worst_px:.2e} px");
    assert!(worst_m <= 1e-9 && worst_px <= 1e-6);
    let visible: usize = seq
        .frames
        .iter()
        .flat_map(|f| &f.visible)
        .filter(|v| **v == Some(true))
        .count();
    let hidden: usize = seq
        .frames
        .iter()
        .flat_map(|f| &f.visible)
        .filter(|v| **v == Some(false))
        .count();
    assert!(
        visible > 0 && hidden > 0,
        "{visible} visible, {hidden} hidden"
    );
}

#[test]
fn shards_merge_to_the_single_run_and_resume_redoes_only_missing_frames() {
    let (t, cam) = ground_truth_of_sequence(10, &[], "full");
    let root = t.path();
    for i in 0..3 {
        let shard = format!("{i}/3");
        let out = format!("s{i}");
        let mut a = gt_args(&cam, &out);
        a.extend(["--shard", &shard]);
        common::hmdkit_ok_in(root, &a);
        assert!(
            !root.join(&out).join("sequence.json").exists(),
            "a shard leaves the index to merge"
        );
    }
    common::hmdkit_ok_in(root, &["gt", "merge", "--out", "merged", "s0", "s1", "s2"]);
    let full = std::fs::read(root.join("full/sequence.json")).unwrap();
    assert_eq!(
        std::fs::read(root.join("merged/sequence.json")).unwrap(),
        full,
        "deterministic merge"
    );
    assert_eq!(
        std::fs::read(root.join("merged/masks/000007.png")).unwrap(),
        std::fs::read(root.join("full/masks/000007.png")).unwrap()
    );
    // A missing shard is named in the merge error.
    let e = common::hmdkit_fails_in(root, &["gt", "merge", "--out", "m2", "s0", "s2"]);
    assert!(e.contains("missing"), "{e}");
    // Resume: two frames lost from an interrupted run are redone, the rest kept.
    std::fs::remove_file(root.join("full/frames/000003.json")).unwrap();
    std::fs::remove_file(root.join("full/frames/000008.json")).unwrap();
    let mut a = gt_args(&cam, "full");
    a.push("--resume");
    let out = common::hmdkit_ok_in(root, &a);
    assert!(out.contains("2 written, 8 already there"), "{out}");
    assert_eq!(
        std::fs::read(root.join("full/sequence.json")).unwrap(),
        full
    );
    let f: FrameGt = serde_json::from_str(
        &std::fs::read_to_string(root.join("full/frames/000003.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(f.frame, 3);
}

#[test]
fn bad_inputs_are_named() {
    let t = common::tmp();
    let root = t.path();
    write_sequence(root, 6, &[]).unwrap();
    let cam = camera_arg();
    // Sequences of different lengths.
    std::fs::remove_file(root.join("smpl/000005.json")).unwrap();
    let e = common::hmdkit_fails_in(root, &gt_args(&cam, "gt"));
    assert!(
        e.contains("different lengths") && e.contains("6 frames") && e.contains("5"),
        "{e}"
    );
    // NaN in a mocap frame.
    write_sequence(root, 6, &[]).unwrap();
    let p = root.join("smpl/000002.json");
    let text = std::fs::read_to_string(&p)
        .unwrap()
        .replacen("0.3,", "NaN,", 1);
    std::fs::write(&p, text).unwrap();
    let e = common::hmdkit_fails_in(root, &gt_args(&cam, "gt2"));
    assert!(e.contains("000002.json"), "{e}");
    assert!(!root.join("gt2/sequence.json").exists());
    // Missing keypoints (confidence 0) make the joint invalid, never a crash.
    write_sequence(root, 6, &[]).unwrap();
    let model = procedural_body(&BodyOptions::default());
    for k in 0..6 {
        let posed = world_body(&model, root, k);
        let mut joints: Vec<Option<nalgebra::Point3<f64>>> =
            posed.joints.iter().map(|j| Some(*j)).collect();
        joints[21] = None; // right wrist lost
        hmdkit::body::easymocap::write_keypoints3d(
            &root.join(format!("kp/{k:06}.json")),
            0,
            &joints,
        )
        .unwrap();
    }
    let mut a = gt_args(&cam, "gt3");
    a.extend(["--keypoints3d", "kp"]);
    common::hmdkit_ok_in(root, &a);
    let seq = sequence(&root.join("gt3"));
    for f in &seq.frames {
        assert!(f.j3d[4].is_none() && !f.valid[4], "right wrist invalid");
        assert!(f.j3d[7].is_some());
    }
}

#[test]
fn ee3d_layout_reads_back_through_an_independent_reader() {
    let Some(py) = common::python_with(&["numpy", "PIL", "h5py"]) else {
        eprintln!(
            "\n*** SKIPPED: no python3 with numpy, PIL and h5py; the EE3D reader check needs them ***\n"
        );
        return;
    };
    let (t, _) = ground_truth_of_sequence(5, &[2], "gt");
    let root = t.path();
    // Events every 1 ms from before the first frame to after the last, one out of the sensor.
    let frame_us: Vec<i64> = sequence(&root.join("gt"))
        .frames
        .iter()
        .map(|f| (f.time_s * 1e6).round() as i64)
        .collect();
    let mut events: Vec<hmdkit::events::Event> = (-5..=(frame_us[4] / 1000 + 5))
        .map(|k| hmdkit::events::Event {
            t_us: k * 1000,
            x: (k.rem_euclid(600)) as i16,
            y: 7,
            on: k % 3 == 0,
        })
        .collect();
    events[3].x = 900;
    std::fs::write(
        root.join("events.aedat4"),
        hmdkit::events::aedat4::write_aedat4(
            &events,
            (640, 480),
            hmdkit::events::aedat4::Compression::Lz4,
            64,
        )
        .unwrap(),
    )
    .unwrap();
    gt_ee3d(
        root,
        "seq01",
        &[
            "--events",
            "events.aedat4",
            "--split",
            "test",
            "--camera",
            &camera_arg(),
        ],
    );
    let out = root.join("read.json");
    let st = std::process::Command::new(&py)
        .arg(common::root().join("tools/ee3d_reader.py"))
        .arg(root.join("EE3D"))
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success(), "the reader failed");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(r["splits"]["test"], serde_json::json!(["seq01"]));
    assert_eq!(r["splits"]["train"], serde_json::json!([]));
    let s = &r["sequences"]["seq01"];
    assert_eq!(s["meta"], serde_json::json!({"height": 480, "width": 640}));
    // events.h5: every event in the sensor, each in the first frame at or after it.
    let kept: Vec<&hmdkit::events::Event> = events.iter().filter(|e| e.x < 640).collect();
    assert_eq!(s["events"]["count"], kept.len());
    assert_eq!(s["events"]["first_t_us"], -5000);
    for k in 0..5 {
        let lo = if k == 0 { i64::MIN } else { frame_us[k - 1] };
        let want = kept
            .iter()
            .filter(|e| e.t_us > lo && e.t_us <= frame_us[k])
            .count();
        assert_eq!(s["events"]["per_frame"][k], want, "frame {k}");
    }
    // Events after the last frame carry an index past the end, none a negative one.
    assert_eq!(
        s["events"]["after_last_frame"],
        kept.iter().filter(|e| e.t_us > frame_us[4]).count()
    );
    assert_eq!(s["events"]["negative_index"], 0);
    authors_code_agrees_with_the_stored_layout(
        &py,
        &root.join("EE3D/seq01"),
        kept.iter().filter(|e| e.t_us <= frame_us[4]).count(),
        kept.iter().filter(|e| e.t_us > frame_us[4]).count(),
    );
    let ce = hmdkit::synth::studio::Studio::reference().t_event_from_head;
    let m: [[f64; 4]; 4] = serde_json::from_value(s["marker_to_fisheye_matrix"].clone()).unwrap();
    let d = hmdkit::geometry::rows_to_iso(&m).inverse() * ce;
    assert!(d.translation.vector.norm() < 1e-9 && d.rotation.angle() < 1e-9);
    let seq = sequence(&root.join("gt"));
    let rows =
        hmdkit::extrinsics::trajectory::read_trajectory(&root.join("trajectory.csv")).unwrap();
    for (k, f) in seq.frames.iter().enumerate() {
        let e = &s["frames"][k];
        assert_eq!(
            e["valid_names"],
            serde_json::json!(hmdkit::body::skeleton::JOINTS)
        );
        let valid: Vec<bool> = e["valid"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v == 1)
            .collect();
        assert_eq!(valid, f.valid, "frame {k}");
        for j in 0..16 {
            let got: Option<Vec<f64>> = serde_json::from_value(e["ego_j3d"][j].clone()).ok();
            match (f.j3d[j], got) {
                (Some(w), Some(g)) => assert!((0..3).all(|c| (w[c] - g[c]).abs() < 1e-12)),
                (None, _) => assert!(e["ego_j3d"][j][0].is_null()),
                (Some(_), None) => panic!("frame {k} joint {j} lost"),
            }
        }
        match rows[k].t_head_from_world {
            Some(wc) => {
                let m: [[f64; 4]; 4] =
                    serde_json::from_value(e["global_to_board_space"].clone()).unwrap();
                let d = hmdkit::geometry::rows_to_iso(&m).inverse() * wc;
                assert!(d.translation.vector.norm() < 1e-9, "frame {k}");
            }
            None => assert!(e["global_to_board_space"][0][0].is_null()),
        }
        // The mask survives JPEG: the pixel count above 127 within 1 %.
        let png = root.join(format!("gt/masks/{k:06}.png"));
        let want = if png.is_file() {
            hmdkit::imageio::read_gray(&png)
                .unwrap()
                .data
                .iter()
                .filter(|v| **v > 127)
                .count()
        } else {
            0
        };
        let got = e["mask_pixels"].as_u64().unwrap() as usize;
        assert!(
            got.abs_diff(want) as f64 <= 0.01 * want as f64 + 1.0,
            "frame {k}: {got} vs {want}"
        );
    }
}

#[test]
fn vertex_sequences_give_the_same_ground_truth_and_a_wrong_count_is_named() {
    let (t, cam) = ground_truth_of_sequence(4, &[], "from_params");
    let root = t.path();
    let model = procedural_body(&BodyOptions::default());
    for k in 0..4 {
        let posed = world_body(&model, root, k);
        hmdkit::body::easymocap::write_vertices(
            &root.join(format!("vertices/{k:06}.json")),
            0,
            &posed.vertices,
        )
        .unwrap();
        let obj: String = posed
            .vertices
            .iter()
            .map(|v| format!("v {} {} {}\n", v.x, v.y, v.z))
            .collect();
        std::fs::create_dir_all(root.join("obj")).unwrap();
        std::fs::write(root.join(format!("obj/{k:06}.obj")), obj).unwrap();
    }
    let args = [
        "gt",
        "run",
        "--quiet",
        "--trajectory",
        "trajectory.csv",
        "--camera",
        &cam,
        "--smpl-model",
        "model.npz",
        "--vertices",
        "vertices",
        "--out",
        "from_vertices",
    ];
    common::hmdkit_ok_in(root, &args);
    let mut obj_args = args.to_vec();
    obj_args[10] = "obj";
    obj_args[12] = "from_obj";
    common::hmdkit_ok_in(root, &obj_args);
    assert_eq!(
        sequence(&root.join("from_obj")).frames,
        sequence(&root.join("from_vertices")).frames,
        "OBJ frames as JSON vertices"
    );
    let (a, b) = (
        sequence(&root.join("from_params")),
        sequence(&root.join("from_vertices")),
    );
    for (x, y) in a.frames.iter().zip(&b.frames) {
        assert_eq!(x.visible, y.visible);
        assert_eq!(x.valid, y.valid);
        for (p, q) in x.j3d.iter().zip(&y.j3d) {
            let (p, q) = (p.unwrap(), q.unwrap());
            assert!((0..3).all(|c| (p[c] - q[c]).abs() < 1e-9), "{p:?} {q:?}");
        }
    }
    assert_eq!(
        std::fs::read(root.join("from_params/masks/000002.png")).unwrap(),
        std::fs::read(root.join("from_vertices/masks/000002.png")).unwrap()
    );
    // One vertex short.
    let p = root.join("vertices/000001.json");
    let mut v = hmdkit::body::easymocap::read_vertices(&p, None).unwrap();
    v.pop();
    hmdkit::body::easymocap::write_vertices(&p, 0, &v).unwrap();
    let mut bad = args.to_vec();
    let last = bad.len() - 1;
    bad[last] = "bad";
    let e = common::hmdkit_fails_in(root, &bad);
    assert!(
        e.contains("000001.json") && e.contains("vertices, but the model has"),
        "{e}"
    );
}

#[test]
fn mcap_holds_skeletons_joints_and_masks_for_foxglove() {
    use foxglove::Decode as _;
    use foxglove::messages::{ImageAnnotations, RawImage, SceneUpdate};
    let (t, _) = ground_truth_of_sequence(3, &[], "gt");
    let root = t.path();
    common::hmdkit_ok_in(root, &["gt", "mcap", "--gt", "gt", "-o", "seq.mcap"]);
    let bytes = std::fs::read(root.join("seq.mcap")).unwrap();
    let msgs: Vec<mcap::Message> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    let topic = |t: &str| {
        msgs.iter()
            .filter(|m| m.channel.topic == t)
            .collect::<Vec<_>>()
    };
    let (sk, j2, mk) = (
        topic("/ego/skeleton"),
        topic("/ego/joints2d"),
        topic("/ego/mask"),
    );
    assert_eq!((sk.len(), j2.len(), mk.len()), (3, 3, 3));
    // Typed Foxglove messages: protobuf with the SDK's schemas.
    let schema = sk[0].channel.schema.as_ref().unwrap();
    assert_eq!(
        (schema.name.as_str(), schema.encoding.as_str()),
        ("foxglove.SceneUpdate", "protobuf")
    );
    assert_eq!(sk[0].channel.message_encoding, "protobuf");
    let seq = sequence(&root.join("gt"));
    let v = SceneUpdate::decode(&sk[1].data[..]).unwrap();
    let e = &v.entities[0];
    assert_eq!(e.frame_id, "event_camera");
    assert_eq!(e.spheres.len(), seq.frames[1].j3d.iter().flatten().count());
    let x = e.spheres[0]
        .pose
        .as_ref()
        .unwrap()
        .position
        .as_ref()
        .unwrap()
        .x;
    assert!((x - seq.frames[1].j3d[0].unwrap()[0]).abs() < 1e-12);
    assert_eq!(e.lines[0].points.len(), 2 * 15, "15 bones");
    let j = ImageAnnotations::decode(&j2[1].data[..]).unwrap();
    assert_eq!(
        j.points[0].points.len(),
        seq.frames[1].j2d.iter().flatten().count()
    );
    let m = RawImage::decode(&mk[2].data[..]).unwrap();
    let png = hmdkit::imageio::read_gray(&root.join("gt/masks/000002.png")).unwrap();
    assert_eq!(&m.data[..], &png.data[..], "raw bytes, not base64");
    assert_eq!((m.width, m.encoding.as_str()), (640, "mono8"));
}

#[test]
fn joints_from_a_y_up_millimetre_csv_match_the_smpl_joints() {
    let (t, cam) = ground_truth_of_sequence(3, &[], "params");
    let root = t.path();
    // The same joints in a Captury-like table: y up, millimetres, 24 SMPL joints.
    let model = procedural_body(&BodyOptions::default());
    let mut csv = String::from("frame");
    for j in 0..24 {
        csv += &format!(",j{j}_x,j{j}_y,j{j}_z");
    }
    csv.push('\n');
    for k in 0..3 {
        let posed = world_body(&model, root, k);
        csv += &k.to_string();
        for p in &posed.joints {
            csv += &format!(",{},{},{}", 1000.0 * p.x, 1000.0 * p.z, -1000.0 * p.y);
        }
        csv.push('\n');
    }
    std::fs::write(root.join("joints.csv"), csv).unwrap();
    let mut a = gt_args(&cam, "table");
    a.extend([
        "--joints",
        "joints.csv",
        "--joints-scale",
        "0.001",
        "--joints-y-up",
    ]);
    common::hmdkit_ok_in(root, &a);
    let (x, y) = (
        sequence(&root.join("params")),
        sequence(&root.join("table")),
    );
    for (f, g) in x.frames.iter().zip(&y.frames) {
        assert_eq!(f.valid, g.valid);
        for (p, q) in f.j3d.iter().zip(&g.j3d) {
            let (p, q) = (p.unwrap(), q.unwrap());
            assert!((0..3).all(|c| (p[c] - q[c]).abs() < 1e-9), "{p:?} {q:?}");
        }
    }
    // 7 source joints and no mapping file: named.
    std::fs::write(
        root.join("seven.csv"),
        "frame,a_x,a_y,a_z\n0,1,2,3\n1,1,2,3\n2,1,2,3\n",
    )
    .unwrap();
    let mut a = gt_args(&cam, "bad");
    a.extend(["--joints", "seven.csv"]);
    let e = common::hmdkit_fails_in(root, &a);
    assert!(e.contains("seven.csv") && e.contains("--mapping"), "{e}");
}

#[test]
fn alignment_by_frame_rate_and_by_sync_file() {
    use hmdkit::extrinsics::trajectory::{read_trajectory, write_trajectory};
    let (t, cam) = ground_truth_of_sequence(10, &[], "full");
    let root = t.path();
    // Event frames at 15 Hz against 30 Hz mocap, one frame past its end.
    let rows = read_trajectory(&root.join("trajectory.csv")).unwrap();
    let half: Vec<_> = (0..6)
        .map(|k| {
            let mut r = rows[(2 * k).min(9)].clone();
            r.frame = k;
            r.name = format!("{k:06}");
            r.time_s = k as f64 / 15.0;
            r
        })
        .collect();
    write_trajectory(&root.join("half.csv"), &half).unwrap();
    let sync: String = (0..5).map(|k| format!("{k},{}\n", 2 * k)).collect();
    std::fs::write(
        root.join("sync.csv"),
        format!("trajectory_frame,mocap_frame\n{sync}"),
    )
    .unwrap();
    let full = sequence(&root.join("full"));
    for (out, extra) in [
        ("by_fps", vec!["--mocap-fps", "30"]),
        ("by_sync", vec!["--sync", "sync.csv"]),
    ] {
        let mut a = gt_args(&cam, out);
        a[4] = "half.csv";
        a.extend(extra);
        common::hmdkit_ok_in(root, &a);
        let s = sequence(&root.join(out));
        for k in 0..5 {
            assert_eq!(s.frames[k].status, "ok");
            for (p, q) in s.frames[k].j3d.iter().zip(&full.frames[2 * k].j3d) {
                let (p, q) = (p.unwrap(), q.unwrap());
                assert!(
                    (0..3).all(|c| (p[c] - q[c]).abs() < 1e-9),
                    "{out} frame {k}"
                );
            }
        }
        assert_eq!(
            s.frames[5].status, "no_mocap",
            "{out}: frame 5 needs mocap frame 10 of 0..9"
        );
    }
}

#[test]
fn eval_of_shifted_predictions_on_the_command_line() {
    let (t, _) = ground_truth_of_sequence(4, &[], "gt");
    let root = t.path();
    let seq = sequence(&root.join("gt"));
    // Predictions 10 mm off along x, as JSON lines; one joint missing in frame 2.
    let mut lines = String::new();
    for (k, f) in seq.frames.iter().enumerate() {
        let j: Vec<Option<[f64; 3]>> = f
            .j3d
            .iter()
            .enumerate()
            .map(|(i, j)| {
                if k == 2 && i == 3 {
                    None
                } else {
                    j.map(|v| [v[0] + 0.01, v[1], v[2]])
                }
            })
            .collect();
        lines += &serde_json::json!({"t_us": k * 33_333, "j3d": j}).to_string();
        lines.push('\n');
    }
    std::fs::write(root.join("pred.jsonl"), lines).unwrap();
    // As a spreadsheet saves it: a byte-order mark, CRLF, a quoted name with a comma.
    std::fs::write(
        root.join("actions.csv"),
        "\u{feff}name,start,end\r\nstand,0,2\r\n\"wave, both hands\",2,4\r\n",
    )
    .unwrap();
    let out = common::hmdkit_ok_in(
        root,
        &[
            "eval",
            "--pred",
            "pred.jsonl",
            "--gt",
            "gt/sequence.json",
            "--actions",
            "actions.csv",
            "--json",
        ],
    );
    let r: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(
        (r["all"]["mpjpe_mm"].as_f64().unwrap() - 10.0).abs() < 1e-6,
        "{}",
        r["all"]
    );
    assert!(r["all"]["pa_mpjpe_mm"].as_f64().unwrap() < 1e-6);
    assert_eq!(r["per_action"][1][0], "wave, both hands");
    // Joint 3 is missing from frame 2's prediction: three frames score it.
    assert_eq!(r["per_joint"][3][1]["frames"], 3);
    assert_eq!(r["per_joint"][4][1]["frames"], 4);
    let e = common::hmdkit_fails_in(
        root,
        &[
            "eval",
            "--pred",
            "gt/frames/000000.json",
            "--gt",
            "gt/sequence.json",
        ],
    );
    assert!(e.contains("000000.json"), "{e}");
}

/// Pickles written by numpy itself (protocols 2 to 5, float64 and float32, Fortran order,
/// big-endian) read back exactly; and `hmdkit eval` scores an EE3D sequence folder.
#[test]
fn numpy_pickles_and_ee3d_folders_read_back() {
    let Some(py) = common::python_with(&["numpy"]) else {
        return;
    };
    let t = common::tmp();
    let script = r#"
import pickle, sys, numpy as np
rng = np.random.default_rng(4)
frames = []
for i in range(3):
    j = rng.normal(size=(16, 3))
    j[5] = np.nan
    frames.append({'ego_j3d': j, 'ego_j2d': rng.normal(size=(16, 2)).astype(np.float32),
                   'global_to_board_space': np.asfortranarray(rng.normal(size=(4, 4)))})
frames[2]['ego_j3d'] = frames[2]['ego_j3d'].astype('>f8')
for proto in (2, 3, 4, 5):
    pickle.dump(frames, open(f'{sys.argv[1]}/p{proto}.pickle', 'wb'), protocol=proto)
flat = np.concatenate([f['ego_j3d'].astype('<f8').ravel() for f in frames] +
                      [f['ego_j2d'].astype('<f8').ravel() for f in frames] +
                      [f['global_to_board_space'].ravel(order='C') for f in frames])
flat.tofile(f'{sys.argv[1]}/want.bin')
"#;
    let ok = std::process::Command::new(&py)
        .args(["-c", script])
        .arg(t.path())
        .status()
        .unwrap()
        .success();
    assert!(ok);
    let want: Vec<f64> = std::fs::read(t.path().join("want.bin"))
        .unwrap()
        .chunks(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let same = |a: f64, b: f64| (a.is_nan() && b.is_nan()) || a == b;
    for proto in 2..=5 {
        let path = t.path().join(format!("p{proto}.pickle"));
        let v = hmdkit::util::pickle::unpickle(&std::fs::read(&path).unwrap()).unwrap();
        let hmdkit::util::pickle::Value::List(items) = v else {
            panic!("protocol {proto}: not a list")
        };
        let mut got = Vec::new();
        for key in ["ego_j3d", "ego_j2d", "global_to_board_space"] {
            for f in &items {
                match f.get(key) {
                    Some(hmdkit::util::pickle::Value::Array(_, d)) => got.extend(d),
                    other => panic!("protocol {proto} {key}: {other:?}"),
                }
            }
        }
        assert_eq!(got.len(), want.len());
        assert!(
            got.iter().zip(&want).all(|(a, b)| same(*a, *b)),
            "protocol {proto}"
        );
        let poses = hmdkit::gt::ee3d::read_poses(&path).unwrap();
        assert_eq!(poses.len(), 3);
        assert!(poses[0][5].is_none() && poses[0][4].is_some());
    }
    // eval with EE3D ground truth: the sequence against its own EE3D copy scores 0.
    let (t2, _) = ground_truth_of_sequence(4, &[], "gt");
    let root = t2.path();
    gt_ee3d(root, "s1", &["--j2d-convention", "physical"]);
    let out = common::hmdkit_ok_in(
        root,
        &[
            "eval",
            "--pred",
            "gt/sequence.json",
            "--gt",
            "EE3D/s1",
            "--json",
        ],
    );
    let r: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(r["all"]["mpjpe_mm"].as_f64().unwrap() < 1e-9, "{out}");
    assert_eq!(r["all"]["frames"], 4);
}

/// The authors' training code, re-stated in `tools/ee3d_authors_check.py`, on a sequence
/// `hmdkit gt ee3d --camera <the authors' intrinsics.json>` wrote: their loader's rotation and
/// projection of the stored joints give the stored `ego_j2d` (so their 2D loss is zero on a
/// perfect prediction), to 0.02 px beyond 25 deg off-axis, where their inverse polynomial is
/// accurate; and their frame lookup finds no pose for events after the last frame.
pub(crate) fn authors_code_agrees_with_the_stored_layout(
    py: &str,
    seq: &Path,
    events_in_frames: usize,
    events_after: usize,
) {
    let out = seq.join("authors.json");
    let st = std::process::Command::new(py)
        .arg(common::root().join("tools/ee3d_authors_check.py"))
        .arg(seq)
        .arg(camera_arg())
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success(), "the authors' check failed");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let joints = r["joints"].as_array().unwrap();
    let (mut checked, mut worst, mut worst_near) = (0, 0.0f64, 0.0f64);
    for j in joints {
        let (off, d) = (
            j["off_axis_deg"].as_f64().unwrap(),
            j["diff_px"].as_f64().unwrap(),
        );
        if off > 25.0 {
            checked += 1;
            worst = worst.max(d);
        } else {
            worst_near = worst_near.max(d);
        }
    }
    eprintln!(
        "authors' projection vs stored ego_j2d: {checked} joints beyond 25 deg, max {worst:.4} px; \
         nearer the axis max {worst_near:.3} px (their inverse polynomial)"
    );
    assert!(checked >= 20, "only {checked} joints beyond 25 deg");
    assert!(worst <= 0.02, "{worst} px");
    assert!(worst_near <= 1.5, "{worst_near} px");
    assert_eq!(r["events"]["annotated"], events_in_frames);
    assert_eq!(r["events"]["not_annotated"], events_after);
}

/// A model in the authors' training frame, as a test double: its k-th step returns frame k's
/// ground truth on disk rotated 180 deg about x, as the authors' loader hands it to training
/// (missing joints as zeros).
struct TrainingFrameTruth {
    contract: hmdkit::infer::Contract,
    poses: Vec<Vec<f32>>,
    k: usize,
}

impl hmdkit::infer::Backend for TrainingFrameTruth {
    fn contract(&self) -> &hmdkit::infer::Contract {
        &self.contract
    }
    fn name(&self) -> &'static str {
        "training-frame truth"
    }
    fn step(&mut self, _: hmdkit::infer::StepInput) -> anyhow::Result<hmdkit::infer::StepOutput> {
        let j3d = self.poses[self.k].clone();
        self.k += 1;
        Ok(hmdkit::infer::StepOutput {
            j3d,
            heatmaps: None,
            seg: None,
            state: None,
        })
    }
}

/// `run` (the streaming runner and its pose writer) with a model that returns the
/// loader-rotated ground truth, then `eval` against the EE3D sequence hmdkit wrote: 0 mm,
/// because the runner turns the training frame back into the camera frame. Without that
/// conversion (the model's frame overridden as `camera`) the same poses score far off.
#[test]
fn run_and_eval_score_zero_for_a_model_in_the_authors_frame() {
    let (t, cam) = ground_truth_of_sequence(5, &[2], "gt");
    let root = t.path();
    gt_ee3d(root, "seq01", &["--camera", &cam]);
    let truth = hmdkit::gt::ee3d::read_poses(&root.join("EE3D/seq01")).unwrap();
    let rotated: Vec<Vec<f32>> = truth
        .iter()
        .map(|f| {
            f.iter()
                .flat_map(|j| {
                    let [x, y, z] = j.unwrap_or([0.0; 3]);
                    [x as f32, -y as f32, -z as f32]
                })
                .collect()
        })
        .collect();
    // Five windows of events, one pose each, paired with the five frames by index.
    let events: Vec<hmdkit::events::Event> = (0..5 * 33)
        .map(|ms: i64| hmdkit::events::Event {
            t_us: ms * 1000 + 500,
            x: (ms * 3 % 640) as i16,
            y: 100,
            on: true,
        })
        .collect();
    let rec = root.join("events.aedat4");
    common::write_events(&rec, &events, (640, 480));
    let score = |frame: Option<hmdkit::infer::J3dFrame>, out: &str| -> String {
        let mut model = TrainingFrameTruth {
            contract: hmdkit::infer::Contract {
                lnes: 0,
                state_inputs: None,
                j3d: 0,
                heatmaps: None,
                seg: None,
                state_outputs: None,
                j3d_frame: hmdkit::infer::J3dFrame::Eventego3dTraining,
                j3d_frame_declared: true,
            },
            poses: rotated.clone(),
            k: 0,
        };
        let mut w = hmdkit::infer::output::PoseWriter::create(&root.join(out), None, None).unwrap();
        let opts = hmdkit::infer::runner::RunOptions {
            j3d_frame: frame,
            ..Default::default()
        };
        let stats = hmdkit::infer::runner::run_stream(
            hmdkit::events::open(&rec).unwrap(),
            &mut model,
            opts,
            &mut |win, o| w.write(win, o),
        )
        .unwrap();
        assert_eq!(stats.steps, 5);
        w.finish().unwrap();
        common::hmdkit_ok_in(root, &["eval", "--pred", out, "--gt", "EE3D/seq01"])
    };
    let converted = score(None, "poses.jsonl");
    assert!(
        converted.contains("| all | 4 | 0.00 | 0.00 |"),
        "{converted}"
    );
    let raw = score(Some(hmdkit::infer::J3dFrame::Camera), "raw.jsonl");
    let mpjpe: f64 = raw
        .lines()
        .find(|l| l.starts_with("| all |"))
        .and_then(|l| l.split('|').nth(3))
        .and_then(|v| v.trim().parse().ok())
        .unwrap();
    assert!(mpjpe > 100.0, "{raw}");
}

/// `kill -9` in the middle of `gt run` (a real signal): no file that looks complete is left
/// (every `frames/*.json` parses, no `sequence.json`), and `--resume` then writes a
/// `sequence.json` byte-identical to an uninterrupted run's.
#[test]
fn killed_gt_run_resumes_to_the_uninterrupted_result() {
    let (t, cam) = ground_truth_of_sequence(40, &[], "full");
    let root = t.path();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_hmdkit"))
        .args(gt_args(&cam, "killed"))
        .current_dir(root)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let frames = root.join("killed/frames");
    let count = || {
        std::fs::read_dir(&frames)
            .map(|d| d.filter(|e| e.is_ok()).count())
            .unwrap_or(0)
    };
    let start = std::time::Instant::now();
    while count() < 3 && start.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    let status = child.wait().unwrap();
    let written = count();
    if status.success() {
        eprintln!("*** gt run finished before the kill; the resume below checks nothing new ***");
    }
    assert!(!root.join("killed/sequence.json").exists() || status.success());
    for e in std::fs::read_dir(&frames).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "json") {
            let text = std::fs::read_to_string(&p).unwrap();
            serde_json::from_str::<FrameGt>(&text)
                .unwrap_or_else(|e| panic!("{}: a partial frame file: {e}", p.display()));
        }
    }
    let mut a = gt_args(&cam, "killed");
    a.push("--resume");
    let out = common::hmdkit_ok_in(root, &a);
    eprintln!("killed after {written} frame files; resume: {out}");
    assert_eq!(
        std::fs::read(root.join("killed/sequence.json")).unwrap(),
        std::fs::read(root.join("full/sequence.json")).unwrap()
    );
}
