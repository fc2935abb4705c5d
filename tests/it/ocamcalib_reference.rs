//! hmdkit's reading of calib_results.txt against an independent Python implementation of
//! OCamCalib's own cam2world / world2cam (tools/ocam_reference.py). Needs python3.

use crate::common;

use std::io::Write;
use std::process::{Command, Stdio};

use hmdkit::camera::formats::{CameraFormat, CameraMeta, format_camera};
use hmdkit::camera::{Camera, CameraModel, Scaramuzza};
use nalgebra::{Point2, Vector3};

#[test]
fn calib_results_txt_matches_the_toolbox_functions() {
    if Command::new("python3").arg("--version").output().is_err() {
        eprintln!("\n*** SKIPPED: python3 not found; this cross-check needs it ***\n");
        return;
    }
    let h = common::headset();
    // A stretched, off-centre camera so every convention (axes, signs, stretch) matters.
    let cam = Scaramuzza::new(
        640,
        480,
        [318.7, 242.1],
        [1.003, 0.0021, -0.0014],
        h.poly.clone(),
    )
    .unwrap();
    let dir = common::tmp();
    let txt = dir.path().join("calib_results.txt");
    std::fs::write(
        &txt,
        format_camera(
            &Camera::Scaramuzza(cam.clone()),
            &CameraMeta::default(),
            CameraFormat::Ocamcalib,
        )
        .unwrap(),
    )
    .unwrap();
    let pixels: Vec<Point2<f64>> = (0..40)
        .map(|i| Point2::new(20.0 + 15.0 * i as f64, 30.0 + 10.5 * i as f64))
        .collect();
    let rays: Vec<Vector3<f64>> = (0..40)
        .map(|i| {
            let off = (2.3 * i as f64).to_radians();
            let az = 0.7 * i as f64;
            Vector3::new(off.sin() * az.cos(), off.sin() * az.sin(), off.cos())
        })
        .collect();
    let mut q = String::new();
    for p in &pixels {
        q += &format!("c2w {} {}\n", p.y, p.x);
    }
    for r in &rays {
        // hmdkit (x right, y down, z forward) -> OCamCalib (x along rows, y along columns, scene at -z).
        q += &format!("w2c {} {} {}\n", r.y, r.x, -r.z);
    }
    let mut child = Command::new("python3")
        .arg(common::root().join("tools/ocam_reference.py"))
        .arg(&txt)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(q.as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let lines: Vec<Vec<f64>> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| l.split_whitespace().map(|t| t.parse().unwrap()).collect())
        .collect();
    for (p, l) in pixels.iter().zip(&lines) {
        let ours = cam.unproject(p).unwrap();
        let theirs = Vector3::new(l[1], l[0], -l[2]);
        assert!(
            (ours - theirs).norm() < 1e-9,
            "cam2world at {p:?}: {ours:?} vs {theirs:?}"
        );
    }
    for (r, l) in rays.iter().zip(&lines[pixels.len()..]) {
        let ours = cam.project_fast(r).unwrap();
        assert!(
            (ours.x - l[1]).abs() < 1e-6 && (ours.y - l[0]).abs() < 1e-6,
            "world2cam of {r:?}: {ours:?} vs {l:?}"
        );
        // And the fast projection agrees with the exact one.
        assert!((cam.project(r).unwrap() - ours).norm() <= 0.01);
    }
}
