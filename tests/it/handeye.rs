//! The hand-eye chain on a synthetic studio: a floor board, a head board on the helmet, the
//! headset's fisheye event camera and an external RGB camera at several places.

use crate::common;

use hmdkit::geometry::pose_difference;

use hmdkit::camera::{Camera, CameraModel};
use hmdkit::extrinsics::handeye::{AverageOptions, handeye};
use hmdkit::geometry::pnp::board_pose;
use hmdkit::synth::studio::Studio;
use nalgebra::{Isometry3, Point2, Point3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

fn studio() -> Studio {
    Studio::reference()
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
        pose_difference(&he.t_event_from_floor, &s.t_world_from_event.inverse()),
        pose_difference(
            &he.t_floor_from_head,
            &(s.t_world_from_event * s.t_event_from_head)
        )
    );
    let (mm, deg) = pose_difference(&he.t_event_from_head, &s.t_event_from_head);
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
    let (mm, deg) = pose_difference(&he.t_event_from_head, &s.t_event_from_head);
    assert!(mm <= 2.0 && deg <= 0.2, "{mm} mm {deg} deg");
}

#[test]
fn handeye_command_on_rendered_images() {
    let s = studio();
    let t = common::tmp();
    let root = t.path();
    s.write(&Camera::Scaramuzza(common::headset()), 2, root, 3)
        .unwrap();
    let inputs = [
        "handeye",
        "--event-camera",
        "event.yaml",
        "--event-images",
        "ev",
        "--rgb-camera",
        "rgb.yaml",
        "--rgb-images",
        "rgb",
        "--floor-target",
        "floor.yaml",
        "--head-target",
        "head.yaml",
    ];
    let so = common::hmdkit_ok_in(root, &[&inputs[..], &["-o", "hmd.yaml"]].concat());
    let est = hmdkit::extrinsics::handeye::read_hmd(&root.join("hmd.yaml")).unwrap();
    let (mm, deg) = pose_difference(&est, &s.t_event_from_head);
    eprintln!("{so}\nhandeye from rendered images: {mm:.3} mm, {deg:.4} deg");
    assert!(!so.contains("REJECTED"), "{so}");
    assert!(mm <= 2.0 && deg <= 0.2, "{mm} mm {deg} deg");

    // `--json`: the same result as one JSON object, and the same hmd.yaml.
    let js = common::hmdkit_ok_in(
        root,
        &[&inputs[..], &["-o", "hmd2.yaml", "--json"]].concat(),
    );
    let v: serde_json::Value = serde_json::from_str(&js).expect("stdout is one JSON object");
    let m = &v["T_event_from_head"];
    let written = hmdkit::extrinsics::handeye::read_hmd(&root.join("hmd2.yaml")).unwrap();
    let rows = hmdkit::geometry::iso_to_rows(&written);
    for (r, row) in rows.iter().enumerate() {
        for (c, x) in row.iter().enumerate() {
            let j = m[r][c].as_f64().unwrap();
            assert!((j - x).abs() < 1e-9, "row {r} col {c}: {j} vs {x}");
        }
    }
    assert_eq!(v["event_images"].as_array().unwrap().len(), 2, "{js}");
    assert_eq!(
        v["rgb_images"].as_array().unwrap().len(),
        s.t_world_from_rgb.len(),
        "{js}"
    );
    assert!(
        v["rgb_images"]
            .as_array()
            .unwrap()
            .iter()
            .all(|c| c["used"] == true)
    );
    assert!(v["event_recording"].is_null());
}

#[test]
fn same_size_targets_are_refused() {
    let s = studio();
    let ev = Camera::Scaramuzza(common::headset());
    let err = hmdkit::extrinsics::handeye::handeye_from_images(
        &ev,
        &[],
        &Camera::Pinhole(s.rgb.clone()),
        &[],
        &s.floor,
        &s.floor,
    )
    .unwrap_err();
    assert!(format!("{err:#}").contains("same size"));
}

/// The floor board in frames reconstructed from events of its slide (the simulator of
/// `synth board --from-events`, long trails, every slide the same way): with the trail fit
/// (`handeye --trails`) its pose is where the board came to rest; the detector's corners put it
/// part-way back along the slide.
#[test]
fn floor_board_pose_from_trailed_frames_with_the_trail_fit() {
    use hmdkit::extrinsics::handeye::event_floor_poses_from_images;
    use hmdkit::synth::board::{RayCache, RenderOptions, random_board_poses};
    use hmdkit::synth::events::{SlideOptions, render_from_slide, slide_direction};
    let cam = common::headset();
    let floor = common::board6x8();
    let render = RenderOptions::default();
    let rays = RayCache::new(&cam, render.supersample);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let poses = random_board_poses(&cam, &floor, 6, 60.0, &mut rng);
    let slide = SlideOptions {
        leak_tau: 0.15,
        one_direction: true,
        ..SlideOptions::default()
    };
    let dir = common::tmp();
    let mut files = Vec::new();
    for (k, pose) in poses.iter().enumerate() {
        let dir_k = slide_direction(k, true);
        let img = render_from_slide(&rays, &floor, pose, dir_k, &slide, &render, &mut rng).unwrap();
        let f = dir.path().join(format!("ev{k}.png"));
        hmdkit::imageio::write_png(&f, &img).unwrap();
        files.push(f);
    }
    let camera = Camera::Scaramuzza(cam.clone());
    // The board's centre: the same point whichever way round a half-turn-symmetric board is
    // labelled.
    let corners = floor.corners_board();
    let centre = corners
        .iter()
        .fold(Point3::origin(), |a, p| a + p.coords / corners.len() as f64);
    let errors_mm = |trails: bool| -> Vec<f64> {
        event_floor_poses_from_images(&camera, &files, &floor, trails)
            .unwrap()
            .iter()
            .map(|(name, pose)| {
                let k: usize = name[2..name.len() - 4].parse().unwrap();
                ((pose * centre) - (poses[k] * centre)).norm() * 1000.0
            })
            .collect()
    };
    let (plain, fitted) = (errors_mm(false), errors_mm(true));
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    eprintln!("floor board from trailed frames, mm: plain {plain:.2?}, trail fit {fitted:.2?}");
    assert!(
        fitted.len() >= 5 && fitted.len() == plain.len(),
        "{fitted:?}"
    );
    assert!(
        mean(&fitted) <= 0.5 * mean(&plain) && fitted.iter().all(|e| *e <= 6.0),
        "trail fit {fitted:.2?} mm against {plain:.2?}"
    );
}
