//! The second look for boards the first one missed: pinhole views through a model
//! (`hmdkit::target::through_model`) and the calibration that uses them
//! (`hmdkit::calib::second_look`).

use crate::common;

use hmdkit::calib::IntrinsicsOptions;
use hmdkit::calib::compare_models;
use hmdkit::calib::pipeline::calibrate_folder;
use hmdkit::camera::Camera;
use hmdkit::imageio::read_gray;
use hmdkit::synth::{BoardSetOptions, BoardSetTruth, RenderOptions, write_board_set};
use hmdkit::target::part::detect_board_or_part;
use hmdkit::target::through_model::{detect_through_model, textured_regions};
use nalgebra::Point2;

/// A blurred, noisy set with boards to 88 deg off-axis, where the first look misses some.
fn render_rim_set(seed: u64, dir: &std::path::Path) -> BoardSetTruth {
    let opts = BoardSetOptions {
        count: 30,
        seed,
        max_off_axis_deg: 88.0,
        render: RenderOptions {
            blur_sigma_px: 1.2,
            noise_sigma: 0.03,
            ..RenderOptions::default()
        },
        from_events: None,
        poses: None,
        close_ups: 0,
    };
    let camera = Camera::Scaramuzza(common::headset());
    write_board_set(&camera, &common::board6x8(), &opts, dir, true).unwrap()
}

/// Mean distance from each corner to the nearest true corner, pixels.
fn nearest_true_px(corners: &[Point2<f64>], truth: &[Option<[f64; 2]>]) -> f64 {
    corners
        .iter()
        .map(|p| {
            truth
                .iter()
                .flatten()
                .map(|t| (p.x - t[0]).hypot(p.y - t[1]))
                .fold(f64::INFINITY, f64::min)
        })
        .sum::<f64>()
        / corners.len() as f64
}

/// Through the true camera, the second look finds the board on every image where the first
/// look does, with corners as close to the truth, and on images where the first look fails.
#[test]
fn views_through_the_model_put_corners_where_the_board_is() {
    let dir = common::tmp();
    let truth = render_rim_set(2, dir.path());
    let cam = common::headset();
    let target = common::board6x8();
    let (mut first, mut second, mut both, mut only_second) = (0, 0, Vec::new(), Vec::new());
    for v in &truth.views {
        let img = read_gray(&dir.path().join(&v.image)).unwrap();
        let a = detect_board_or_part(&img, &target).ok().flatten();
        let b = detect_through_model(&img, &target, &cam, true).unwrap();
        first += a.is_some() as usize;
        second += b.is_some() as usize;
        match (&a, &b) {
            (Some(a), Some(b)) => both.push((
                nearest_true_px(&a.corners, &v.corners_px),
                nearest_true_px(&b.corners, &v.corners_px),
            )),
            (None, Some(b)) => {
                let e = nearest_true_px(&b.corners, &v.corners_px);
                eprintln!(
                    "{}: only the second look, {e:.3} px from the truth",
                    v.image
                );
                only_second.push(e);
            }
            _ => {}
        }
    }
    let mean = |k: usize| {
        both.iter()
            .map(|e| if k == 0 { e.0 } else { e.1 })
            .sum::<f64>()
            / both.len() as f64
    };
    eprintln!(
        "first look {first}, second look {second} of {}; on the {} both found: {:.3} / {:.3} px",
        truth.views.len(),
        both.len(),
        mean(0),
        mean(1)
    );
    assert!(second + 1 >= first, "second look {second}, first {first}");
    assert!(
        mean(1) <= mean(0) + 0.02,
        "second look {:.3} px from the truth, first {:.3}",
        mean(1),
        mean(0)
    );
    assert!(
        !only_second.is_empty(),
        "no board only the second look finds"
    );
    assert!(
        only_second.iter().all(|&e| e < 1.0),
        "second-look-only boards: {only_second:?} px"
    );
}

/// The regions a board is looked for in: one per board on a frame of two boards, none on a
/// flat one.
#[test]
fn textured_regions_find_each_board() {
    let dir = common::tmp();
    let truth = render_rim_set(3, dir.path());
    let img = read_gray(&dir.path().join(&truth.views[0].image)).unwrap();
    let regions = textured_regions(&img, 2).unwrap();
    assert!(!regions.is_empty());
    let c = regions[0].centre_px;
    let xs: Vec<f64> = truth.views[0]
        .corners_px
        .iter()
        .flatten()
        .map(|p| p[0])
        .collect();
    let ys: Vec<f64> = truth.views[0]
        .corners_px
        .iter()
        .flatten()
        .map(|p| p[1])
        .collect();
    let within = |v: f64, s: &[f64]| {
        v >= s.iter().copied().fold(f64::INFINITY, f64::min) - 20.0
            && v <= s.iter().copied().fold(f64::NEG_INFINITY, f64::max) + 20.0
    };
    assert!(
        within(c.x, &xs) && within(c.y, &ys),
        "the largest region at ({:.0}, {:.0}) is not on the board",
        c.x,
        c.y
    );
    let flat = hmdkit::imageio::GrayImage {
        width: 64,
        height: 48,
        data: vec![128; 64 * 48],
    };
    assert!(textured_regions(&flat, 2).unwrap().is_empty());
}

/// In the calibration, a board the second look finds is kept where the first model explains
/// it as well as the views found directly; the status says which were found so, and the model
/// is no further from the truth than without the second look. Frames from event slides (the
/// default simulation, 20 views of seed 5): measured 19 views, 0.382 / 0.719 px mean / max
/// from the truth without it; 20 views, 0.332 / 0.655 px with it.
#[test]
fn the_second_look_adds_boards_the_first_model_explains() {
    let dir = common::tmp();
    let opts = BoardSetOptions {
        count: 20,
        seed: 5,
        max_off_axis_deg: 78.0,
        render: RenderOptions::default(),
        from_events: Some(hmdkit::synth::events::SlideOptions::default()),
        poses: None,
        close_ups: 0,
    };
    let camera = Camera::Scaramuzza(common::headset());
    write_board_set(&camera, &common::board6x8(), &opts, dir.path(), true).unwrap();
    let target = common::board6x8();
    let run = |second_look: bool| {
        let opts = IntrinsicsOptions {
            bootstrap_resamples: 0,
            second_look,
            ..IntrinsicsOptions::default()
        };
        calibrate_folder(dir.path(), &target, &opts, None, true).unwrap()
    };
    let (det_a, cal_a) = run(false);
    let (det_b, cal_b) = run(true);
    let cam = common::headset();
    let (a, b) = (
        compare_models(&cam, &cal_a.camera, 90.0).unwrap(),
        compare_models(&cam, &cal_b.camera, 90.0).unwrap(),
    );
    let again: Vec<&str> = det_b
        .status
        .iter()
        .filter(|s| s.second_look)
        .map(|s| s.image.as_str())
        .collect();
    eprintln!(
        "without: {} views, {a:?}\nwith: {} views (second look: {again:?}), {b:?}",
        det_a.views.len(),
        det_b.views.len()
    );
    assert!(det_a.status.iter().all(|s| !s.second_look));
    assert!(!again.is_empty(), "the second look found no board");
    assert_eq!(det_b.views.len(), det_a.views.len() + again.len());
    for name in &again {
        let s = det_b.status.iter().find(|s| s.image == *name).unwrap();
        assert_eq!(s.status, "found");
        assert!(det_b.views.iter().any(|v| v.name == *name));
    }
    assert!(
        b.max_px <= a.max_px + 0.02 && b.mean_px <= a.mean_px + 0.01,
        "with the second look {b:?}, without {a:?}"
    );
}
