//! Board poses: beyond 90 deg off-axis on the fisheye (where pinhole-style solves fail), and
//! on a pinhole RGB camera (cross-checked with OpenCV's solvePnP).

use crate::common;

use hmdkit::geometry::pose_difference;

use hmdkit::camera::{Camera, CameraModel, Pinhole, off_axis_angle};
use hmdkit::geometry::pnp::board_pose;
use hmdkit::target::Target;
use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion, Vector3};
use opencv::core::{Mat, Point2f, Point3f, Vector};
use opencv::prelude::*;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// OpenCV's solvePnP (iterative) on a board's corners; `None` when it reports failure.
fn opencv_pnp(
    target: &Target,
    img: &Vector<Point2f>,
    k: &Mat,
    dist: &Mat,
) -> Option<Isometry3<f64>> {
    let obj: Vector<Point3f> = target
        .corners_board()
        .iter()
        .map(|p| Point3f::new(p.x as f32, p.y as f32, 0.0))
        .collect();
    let mut rvec = Mat::default();
    let mut tvec = Mat::default();
    let ok = opencv::calib3d::solve_pnp(
        &obj,
        img,
        k,
        dist,
        &mut rvec,
        &mut tvec,
        false,
        opencv::calib3d::SOLVEPNP_ITERATIVE,
    )
    .unwrap_or(false);
    let v = |m: &Mat| {
        Vector3::new(
            *m.at::<f64>(0).unwrap(),
            *m.at::<f64>(1).unwrap(),
            *m.at::<f64>(2).unwrap(),
        )
    };
    ok.then(|| {
        Isometry3::from_parts(
            Translation3::from(v(&tvec)),
            UnitQuaternion::from_scaled_axis(v(&rvec)),
        )
    })
}

fn noisy_corners(
    cam: &dyn CameraModel,
    target: &Target,
    pose: &Isometry3<f64>,
    sigma: f64,
    seed: u64,
) -> Vec<Point2<f64>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let n = Normal::new(0.0, sigma).unwrap();
    target
        .corners_board()
        .iter()
        .map(|p| {
            let q = cam.project(&(pose * p).coords).expect("imaged");
            Point2::new(q.x + n.sample(&mut rng), q.y + n.sample(&mut rng))
        })
        .collect()
}

/// A board centred 90 deg off-axis (to the right), facing the camera.
/// A board in a plane that crosses the sensor plane beside the camera, seen at a grazing angle
/// (like a floor board for a head-mounted camera looking ahead): its corners lie between about
/// 80 and 95 deg off-axis, on both sides of 90 deg.
fn grazing_pose(target: &Target) -> Isometry3<f64> {
    let xb = Vector3::new(0.0, -1.0, 0.0);
    let yb = Vector3::new(1.0, 0.0, -0.25).normalize();
    let zb = xb.cross(&yb);
    let rot = UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_basis_unchecked(&[
        xb, yb, zb,
    ]));
    let s = target.square_size_m;
    let half_width = 0.5 * (target.inner_corners.cols - 1) as f64 * s;
    // Corner 0 at x = 0.45 m, the board centred on y = 0.
    let origin = Vector3::new(0.45, half_width, 0.075);
    Isometry3::from_parts(Translation3::from(origin), rot)
}

#[test]
fn fisheye_pose_with_corners_beyond_90_degrees() {
    let cam = common::headset();
    let target = Target::checkerboard("floor", 7, 10, 0.1);
    let truth = grazing_pose(&target);
    let offs: Vec<f64> = target
        .corners_board()
        .iter()
        .map(|p| off_axis_angle(&(truth * p).coords).to_degrees())
        .collect();
    let (lo, hi) = (
        offs.iter().copied().fold(180.0, f64::min),
        offs.iter().copied().fold(0.0, f64::max),
    );
    assert!(
        (79.0..=82.0).contains(&lo) && (92.0..=100.0).contains(&hi),
        "corners span {lo:.1}..{hi:.1} deg"
    );
    assert!(
        offs.iter().filter(|o| **o > 90.0).count() > 10,
        "corners on both sides of 90 deg"
    );
    let corners = noisy_corners(&cam, &target, &truth, 0.3, 1);
    let est = board_pose(
        &Camera::Scaramuzza(cam.clone()),
        &target.corners_board(),
        &corners,
    )
    .unwrap();
    let (mm, deg) = pose_difference(&est.t_camera_from_board, &truth);
    eprintln!(
        "fisheye pose, corners {lo:.1}..{hi:.1} deg: {mm:.2} mm, {deg:.3} deg; rms {:.3} px; std {:?} deg {:?} mm",
        est.rms_px, est.std_rotation_deg, est.std_translation_mm
    );
    assert!(mm <= 2.0 && deg <= 0.2, "{mm} mm, {deg} deg");
    assert!(est.rms_px < 0.5);

    // A pinhole-style solve (normalised image coordinates x/z, y/z, OpenCV's solvePnP) fails.
    let img: Vector<Point2f> = corners
        .iter()
        .map(|p| {
            let b = cam.unproject(p).unwrap();
            Point2f::new((b.x / b.z) as f32, (b.y / b.z) as f32)
        })
        .collect();
    let k = Mat::eye(3, 3, opencv::core::CV_64F)
        .unwrap()
        .to_mat()
        .unwrap();
    if let Some(cv) = opencv_pnp(&target, &img, &k, &Mat::default()) {
        let (mm, deg) = pose_difference(&cv, &truth);
        eprintln!("pinhole-style solve: {mm:.1} mm, {deg:.2} deg");
        assert!(
            mm > 50.0 || deg > 2.0,
            "the pinhole-style solve should fail here, got {mm} mm {deg} deg"
        );
    }
}

#[test]
fn pinhole_pose_agrees_with_opencv() {
    let cam = Pinhole::new(
        1920,
        1080,
        [1400.0, 1398.0],
        [955.0, 545.0],
        [-0.12, 0.05, 0.0005, -0.0003, 0.0],
    )
    .unwrap();
    let target = common::board6x8();
    let truth = Isometry3::from_parts(
        Translation3::new(-0.3, -0.2, 3.0),
        UnitQuaternion::from_euler_angles(0.4, -0.3, 0.2),
    );
    let corners = noisy_corners(&cam, &target, &truth, 0.3, 2);
    let est = board_pose(
        &Camera::Pinhole(cam.clone()),
        &target.corners_board(),
        &corners,
    )
    .unwrap();
    let (mm, deg) = pose_difference(&est.t_camera_from_board, &truth);
    assert!(mm <= 5.0 && deg <= 0.2, "{mm} mm {deg} deg");
    // OpenCV on the same input.
    let img: Vector<Point2f> = corners
        .iter()
        .map(|p| Point2f::new(p.x as f32, p.y as f32))
        .collect();
    let k = Mat::from_slice_2d(&[
        [1400.0f64, 0.0, 955.0],
        [0.0, 1398.0, 545.0],
        [0.0, 0.0, 1.0],
    ])
    .unwrap();
    let d = Mat::from_slice(&[-0.12f64, 0.05, 0.0005, -0.0003, 0.0])
        .unwrap()
        .try_clone()
        .unwrap();
    let cv = opencv_pnp(&target, &img, &k, &d).expect("OpenCV solves the pinhole case");
    let (mm, deg) = pose_difference(&est.t_camera_from_board, &cv);
    eprintln!(
        "pinhole pose vs truth {:?}, vs OpenCV {mm:.3} mm {deg:.4} deg",
        pose_difference(&est.t_camera_from_board, &truth)
    );
    assert!(
        mm < 0.5 && deg < 0.01,
        "hmdkit and OpenCV disagree: {mm} mm {deg} deg"
    );
}
