//! The hand-eye chain on a synthetic studio: a floor board, a head board on the helmet, the
//! headset's fisheye event camera and an external RGB camera at several places.

mod common;

use hmdkit::calib::handeye::{AverageOptions, handeye};
use hmdkit::calib::pnp::board_pose;
use hmdkit::camera::formats::{CameraMeta, write_camera};
use hmdkit::camera::{Camera, CameraModel, Pinhole};
use hmdkit::imageio::write_png;
use hmdkit::synth::RenderOptions;
use hmdkit::synth::board::{RayCache, finish_image, render_scene};
use hmdkit::target::Target;
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

struct Studio {
    floor: Target,
    head: Target,
    /// World = floor board frame (z into the floor).
    t_world_from_event: Isometry3<f64>,
    t_event_from_head: Isometry3<f64>,
    rgb: Pinhole,
    t_world_from_rgb: Vec<Isometry3<f64>>,
}

fn look_at(eye: Vector3<f64>, target: Vector3<f64>, down_hint: Vector3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let x = down_hint.cross(&z).normalize();
    let y = z.cross(&x);
    let rot = UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_basis_unchecked(&[
        x, y, z,
    ]));
    Isometry3::from_parts(Translation3::from(eye), rot)
}

fn studio() -> Studio {
    // 7 x 10 squares: one odd and one even count, so the colours fix the labelling.
    let floor = Target::checkerboard("floor-6x9-100mm", 6, 9, 0.1);
    // One odd and one even square count: the colours fix the corner labelling.
    let head = Target::checkerboard("head-5x6-50mm", 5, 6, 0.05);
    // The headset 0.7 m above the floor board, tilted, looking down at it.
    let t_world_from_event = Isometry3::from_parts(
        Translation3::new(0.35, 0.25, -0.7),
        UnitQuaternion::from_euler_angles(0.3, -0.2, 0.4),
    );
    // The head board 11 cm behind the lens, printed side up (its z along the camera's z).
    let t_event_from_head = Isometry3::from_parts(
        Translation3::new(-0.12, -0.09, -0.11),
        UnitQuaternion::from_euler_angles(0.05, -0.04, 0.1),
    );
    let rgb = Pinhole::new(
        1920,
        1080,
        [1400.0, 1400.0],
        [959.5, 539.5],
        [-0.08, 0.03, 0.0, 0.0, 0.0],
    )
    .unwrap();
    // RGB cameras around the scene, 1.5 to 2.2 m from it, at different heights.
    let mid = Vector3::new(0.4, 0.3, -0.35);
    let t_world_from_rgb = [
        (2.0, 0.3, -1.6),
        (0.4, 2.0, -1.8),
        (1.7, 1.6, -1.2),
        (-0.9, 1.4, -1.7),
        (2.0, -0.8, -1.9),
        (1.2, 1.9, -2.1),
    ]
    .iter()
    .map(|&(x, y, z)| look_at(Vector3::new(x, y, z), mid, Vector3::new(0.0, 0.0, 1.0)))
    .collect();
    Studio {
        floor,
        head,
        t_world_from_event,
        t_event_from_head,
        rgb,
        t_world_from_rgb,
    }
}

fn noisy(
    cam: &dyn CameraModel,
    board: &[Point3<f64>],
    t: &Isometry3<f64>,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Vec<Point2<f64>> {
    let n = Normal::new(0.0, 0.3).unwrap();
    board
        .iter()
        .map(|p| {
            let q = cam.project(&(t * p).coords).expect("imaged");
            assert!(cam.in_image(&q), "corner outside the image: {q:?}");
            Point2::new(q.x + n.sample(rng), q.y + n.sample(rng))
        })
        .collect()
}

fn error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d = a.inverse() * b;
    (
        d.translation.vector.norm() * 1e3,
        d.rotation.angle().to_degrees(),
    )
}

#[test]
fn chain_from_noisy_corners_within_2_mm_and_0_2_deg() {
    let s = studio();
    let ev = Camera::Scaramuzza(common::headset());
    let rgb = Camera::Pinhole(s.rgb.clone());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    let t_event_from_floor = s.t_world_from_event.inverse();
    let events: Vec<(String, Isometry3<f64>)> = (0..12)
        .map(|k| {
            let c = noisy(&ev, &s.floor.corners_board(), &t_event_from_floor, &mut rng);
            (
                format!("ev{k}"),
                board_pose(&ev, &s.floor.corners_board(), &c)
                    .unwrap()
                    .t_camera_from_board,
            )
        })
        .collect();
    let t_world_from_head = s.t_world_from_event * s.t_event_from_head;
    let rgbs: Vec<(String, Isometry3<f64>, Isometry3<f64>)> = s
        .t_world_from_rgb
        .iter()
        .enumerate()
        .map(|(k, w)| {
            let t_rgb_from_floor = w.inverse();
            let t_rgb_from_head = w.inverse() * t_world_from_head;
            let cf = noisy(&rgb, &s.floor.corners_board(), &t_rgb_from_floor, &mut rng);
            let ch = noisy(&rgb, &s.head.corners_board(), &t_rgb_from_head, &mut rng);
            let pf = board_pose(&rgb, &s.floor.corners_board(), &cf)
                .unwrap()
                .t_camera_from_board;
            let ph = board_pose(&rgb, &s.head.corners_board(), &ch)
                .unwrap()
                .t_camera_from_board;
            (format!("rgb{k}"), pf, ph)
        })
        .collect();
    let he = handeye(&events, &rgbs, &AverageOptions::default()).unwrap();
    eprintln!(
        "M_E error {:?}, T_floor_from_head error {:?}",
        error(&he.t_event_from_floor, &s.t_world_from_event.inverse()),
        error(
            &he.t_floor_from_head,
            &(s.t_world_from_event * s.t_event_from_head)
        )
    );
    let (mm, deg) = error(&he.t_event_from_head, &s.t_event_from_head);
    eprintln!(
        "M_CE error: {mm:.3} mm, {deg:.4} deg; tables {:?} {:?}",
        he.event_table, he.rgb_table
    );
    assert!(mm <= 2.0 && deg <= 0.2, "{mm} mm, {deg} deg");
    assert!(he.rgb_table.iter().all(|c| c.used) && he.event_table.iter().all(|c| c.used));
}

#[test]
fn an_inconsistent_rgb_image_is_rejected_and_named() {
    let s = studio();
    let rgb = Camera::Pinhole(s.rgb.clone());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let t_world_from_head = s.t_world_from_event * s.t_event_from_head;
    let mut rgbs = Vec::new();
    for (k, w) in s.t_world_from_rgb.iter().enumerate() {
        // Image 2 was taken after the helmet moved by 3 cm: its head board is elsewhere.
        let moved = if k == 2 {
            Isometry3::translation(0.03, 0.0, 0.0) * t_world_from_head
        } else {
            t_world_from_head
        };
        let cf = noisy(&rgb, &s.floor.corners_board(), &w.inverse(), &mut rng);
        let ch = noisy(
            &rgb,
            &s.head.corners_board(),
            &(w.inverse() * moved),
            &mut rng,
        );
        rgbs.push((
            format!("rgb{k}.png"),
            board_pose(&rgb, &s.floor.corners_board(), &cf)
                .unwrap()
                .t_camera_from_board,
            board_pose(&rgb, &s.head.corners_board(), &ch)
                .unwrap()
                .t_camera_from_board,
        ));
    }
    let events = vec![("ev0".to_string(), s.t_world_from_event.inverse())];
    let he = handeye(&events, &rgbs, &AverageOptions::default()).unwrap();
    let rejected: Vec<&str> = he
        .rgb_table
        .iter()
        .filter(|c| !c.used)
        .map(|c| c.image.as_str())
        .collect();
    assert_eq!(rejected, vec!["rgb2.png"]);
    let (mm, deg) = error(&he.t_event_from_head, &s.t_event_from_head);
    assert!(mm <= 2.0 && deg <= 0.2, "{mm} mm {deg} deg");
}

#[test]
fn handeye_command_on_rendered_images() {
    let s = studio();
    let t = common::tmp();
    let root = t.path();
    let head_cam = common::headset();
    let ev = Camera::Scaramuzza(head_cam.clone());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let opts = RenderOptions::default();
    std::fs::create_dir_all(root.join("ev")).unwrap();
    std::fs::create_dir_all(root.join("rgb")).unwrap();
    let t_event_from_floor = s.t_world_from_event.inverse();
    let t_event_from_head = s.t_event_from_head;
    let rays = RayCache::new(&ev, 3);
    for k in 0..2 {
        let refl = render_scene(
            &rays,
            &[
                (&s.floor, &t_event_from_floor),
                (&s.head, &t_event_from_head),
            ],
            &opts,
        );
        write_png(
            &root.join(format!("ev/ev{k}.png")),
            &finish_image(640, 480, refl, &opts, &mut rng).unwrap(),
        )
        .unwrap();
    }
    let rgb_cam = Camera::Pinhole(s.rgb.clone());
    let rgb_rays = RayCache::new(&rgb_cam, 2);
    let t_world_from_head = s.t_world_from_event * s.t_event_from_head;
    for (k, w) in s.t_world_from_rgb.iter().enumerate() {
        let (tf, th) = (w.inverse(), w.inverse() * t_world_from_head);
        let refl = render_scene(&rgb_rays, &[(&s.floor, &tf), (&s.head, &th)], &opts);
        write_png(
            &root.join(format!("rgb/rgb{k}.png")),
            &finish_image(1920, 1080, refl, &opts, &mut rng).unwrap(),
        )
        .unwrap();
    }
    if let Ok(k) = std::env::var("KEEP_RENDER") {
        std::process::Command::new("cp")
            .args(["-r", root.join("rgb").to_str().unwrap(), &k])
            .status()
            .unwrap();
        return;
    }
    write_camera(&root.join("event.yaml"), &ev, &CameraMeta::default(), None).unwrap();
    write_camera(
        &root.join("rgb.yaml"),
        &rgb_cam,
        &CameraMeta::default(),
        None,
    )
    .unwrap();
    std::fs::write(
        root.join("head.yaml"),
        serde_yaml_ng::to_string(&s.head).unwrap(),
    )
    .unwrap();
    std::fs::write(
        root.join("floor.yaml"),
        serde_yaml_ng::to_string(&s.floor).unwrap(),
    )
    .unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hmdkit"))
        .args([
            "handeye",
            "--event-camera",
            "event.yaml",
            "--event-images",
            "ev",
            "--rgb-camera",
            "rgb.yaml",
            "--rgb-images",
            "rgb",
        ])
        .args([
            "--floor-target",
            "floor.yaml",
            "--head-target",
            "head.yaml",
            "-o",
            "hmd.yaml",
        ])
        .current_dir(root)
        .output()
        .unwrap();
    let (so, se) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{so}\n{se}");
    let v: serde_yaml_ng::Value =
        serde_yaml_ng::from_str(&std::fs::read_to_string(root.join("hmd.yaml")).unwrap()).unwrap();
    let m: Vec<Vec<f64>> = serde_yaml_ng::from_value(v["T_event_from_head"].clone()).unwrap();
    let rows: [[f64; 4]; 4] = std::array::from_fn(|i| std::array::from_fn(|j| m[i][j]));
    let est = hmdkit::synth::board::rows_to_iso(&rows);
    let (mm, deg) = error(&est, &s.t_event_from_head);
    eprintln!("{so}\nhandeye from rendered images: {mm:.3} mm, {deg:.4} deg");
    assert!(!so.contains("REJECTED"), "{so}");
    assert!(mm <= 2.0 && deg <= 0.2, "{mm} mm {deg} deg");
}
