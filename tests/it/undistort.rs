//! Perspective and equirectangular views of a fisheye frame.

use crate::common;

use hmdkit::camera::CameraModel;
use hmdkit::camera::views::{equirectangular, perspective};
use hmdkit::imageio::remap;
use hmdkit::synth::RenderOptions;
use hmdkit::synth::board::{RayCache, render_board};
use hmdkit::target::detect::detect_board;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;

/// Largest distance of a corner from the straight line through its row's end corners.
fn straightness(corners: &[nalgebra::Point2<f64>], rows: usize, cols: usize) -> f64 {
    let mut worst: f64 = 0.0;
    for r in 0..rows {
        let a = corners[r * cols];
        let b = corners[r * cols + cols - 1];
        let d = (b - a).normalize();
        for c in 0..cols {
            let v = corners[r * cols + c] - a;
            worst = worst.max((v.x * d.y - v.y * d.x).abs());
        }
    }
    worst
}

#[test]
fn perspective_view_is_a_pinhole_camera() {
    // Every output pixel samples the fisheye where the virtual pinhole's ray lands: check it
    // against the model for scene points, through the pinhole's own projection.
    let cam = common::headset();
    let (w, h, hfov, yaw, pitch) = (800u32, 600u32, 90.0f64, -50.0f64, 10.0f64);
    let map = perspective(&cam, w, h, hfov, yaw, pitch);
    let f = 0.5 * w as f64 / (0.5 * hfov.to_radians()).tan();
    let rot = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), yaw.to_radians())
        * nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), -pitch.to_radians());
    let mut worst: f64 = 0.0;
    for (x, y) in [(0u32, 0u32), (400, 300), (799, 599), (123, 456), (700, 50)] {
        let ray = rot * Vector3::new((x as f64 - 399.5) / f, (y as f64 - 299.5) / f, 1.0);
        let expect = cam.project(&ray).unwrap();
        let got = map.src[(y * w + x) as usize];
        worst = worst.max((expect.x - got[0] as f64).hypot(expect.y - got[1] as f64));
    }
    assert!(worst < 1e-3, "{worst}");
}

#[test]
fn perspective_view_straightens_a_board() {
    let cam = common::headset();
    let target = common::board6x8();
    // A board 50 deg to the left, facing the camera.
    let face = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -0.87);
    let centre_board = Vector3::new(0.41, 0.29, 0.0);
    let pose = Isometry3::from_parts(
        Translation3::from(Vector3::new(-0.77, 0.0, 0.64) * 1.3 - face * centre_board),
        face,
    );
    let rays = RayCache::new(&cam, 3);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let opts = RenderOptions {
        noise_sigma: 0.0,
        ..Default::default()
    };
    let (img, _) =
        render_board(&cam, &rays, &target, &pose, &opts, &mut rng, String::new()).unwrap();
    let view = remap(&img, &perspective(&cam, 800, 600, 90.0, -50.0, 0.0)).unwrap();
    let det = detect_board(&view, &target)
        .unwrap()
        .expect("board found in the perspective view");
    // Detection noise on the magnified view only; the rows are straight.
    let straight = straightness(&det.corners, 6, 8);
    assert!(straight < 1.0, "perspective rows bend by {straight} px");
}

#[test]
fn equirectangular_view_centre_is_the_optical_axis() {
    let cam = common::headset();
    let map = equirectangular(&cam, 361, 181, 180.0, 90.0);
    let centre = map.src[90 * 361 + 180];
    let axis = cam.project(&Vector3::new(0.0, 0.0, 1.0)).unwrap();
    // Pixel 180 covers longitudes (-0.5, 0.5) deg: its centre is on the axis.
    assert!((centre[0] as f64 - axis.x).abs() < 0.01 && (centre[1] as f64 - axis.y).abs() < 0.01);
    // 90 deg to the right is at the model's 90 deg radius.
    let right = map.src[90 * 361 + 360];
    let q = cam
        .project(&Vector3::new(
            (89.75f64).to_radians().sin(),
            0.0,
            (89.75f64).to_radians().cos(),
        ))
        .unwrap();
    assert!((right[0] as f64 - q.x).abs() < 0.01);
}
