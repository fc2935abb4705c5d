//! Intrinsic calibration against synthetic truth: the authors' headset camera, boards
//! reaching beyond 85 deg off-axis.

mod common;

use hmdkit::calib::intrinsics::View;
use hmdkit::calib::pipeline::calibrate_folder;
use hmdkit::calib::{IntrinsicsOptions, calibrate, compare_models};
use hmdkit::camera::{Camera, CameraModel, off_axis_angle};
use hmdkit::synth::events::SlideOptions;
use hmdkit::synth::{BoardSetOptions, RenderOptions, random_board_poses, write_board_set};
use nalgebra::Point2;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

#[test]
fn noisy_corners_recover_the_headset_model() {
    let cam = common::headset();
    let target = common::board6x8();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let poses = random_board_poses(&cam, &target, 64, 78.0, &mut rng);
    assert_eq!(poses.len(), 64);
    let noise = Normal::new(0.0, 0.1).unwrap();
    let board = target.corners_board();
    let mut max_off: f64 = 0.0;
    let views: Vec<View> = poses
        .iter()
        .enumerate()
        .map(|(k, t)| View {
            name: format!("view{k}"),
            corners_px: board
                .iter()
                .map(|p| {
                    let pc = t * p;
                    max_off = max_off.max(off_axis_angle(&pc.coords).to_degrees());
                    let q = cam.project(&pc.coords).unwrap();
                    Point2::new(q.x + noise.sample(&mut rng), q.y + noise.sample(&mut rng))
                })
                .collect(),
        })
        .collect();
    assert!(
        max_off > 85.0,
        "boards must reach beyond 85 deg off-axis, got {max_off:.1}"
    );
    let cal = calibrate(&views, &board, 640, 480, &IntrinsicsOptions::default()).unwrap();
    let cmp = compare_models(&cam, &cal.camera, 90.0).unwrap();
    eprintln!("noisy corners: {cmp:?}; rms {:.4} px", cal.rms_error_px);
    assert!(cmp.max_px <= 0.3, "max {} px", cmp.max_px);
    assert!(cmp.mean_px <= 0.15, "mean {} px", cmp.mean_px);
    // Noise alone: RMS Euclidean = sqrt(2) sigma sqrt((m - n) / m).
    let m = (views.len() * board.len() * 2) as f64;
    let n = (8 + 6 * views.len()) as f64;
    let expected = 2f64.sqrt() * 0.1 * ((m - n) / m).sqrt();
    let rel = (cal.rms_error_px - expected).abs() / expected;
    assert!(
        rel <= 0.15,
        "RMS {} vs noise-only {expected} ({:.1} %)",
        cal.rms_error_px,
        rel * 100.0
    );
    assert_eq!(cal.corners_rejected, 0);
    assert!(cal.inverse_poly_max_error_px <= 0.01);
}

fn render_and_calibrate(
    events: Option<SlideOptions>,
    count: usize,
    seed: u64,
) -> (hmdkit::calib::ModelComparison, usize) {
    let cam = common::headset();
    let target = common::board6x8();
    let dir = common::tmp();
    let opts = BoardSetOptions {
        count,
        seed,
        max_off_axis_deg: 78.0,
        render: RenderOptions::default(),
        from_events: events,
        poses: None,
    };
    write_board_set(
        &Camera::Scaramuzza(cam.clone()),
        &target,
        &opts,
        dir.path(),
        true,
    )
    .unwrap();
    let (det, cal) = calibrate_folder(
        dir.path(),
        &target,
        &IntrinsicsOptions {
            bootstrap_resamples: 0,
            ..IntrinsicsOptions::default()
        },
        None,
        true,
    )
    .unwrap();
    let cmp = compare_models(&cam, &cal.camera, 90.0).unwrap();
    eprintln!(
        "found {} of {count}; mean {:.4} px rms {:.4} px; vs truth {cmp:?}",
        det.views.len(),
        cal.mean_error_px,
        cal.rms_error_px
    );
    (cmp, det.views.len())
}

#[test]
fn rendered_boards_with_own_detection_recover_the_headset_model() {
    let (cmp, found) = render_and_calibrate(None, 40, 3);
    assert!(found >= 38, "board found in {found} of 40");
    assert!(cmp.max_px <= 0.3, "max {} px", cmp.max_px);
    assert!(cmp.mean_px <= 0.15, "mean {} px", cmp.mean_px);
}

#[test]
fn frames_from_event_slides_recover_the_headset_model() {
    let (cmp, found) = render_and_calibrate(Some(SlideOptions::default()), 40, 5);
    assert!(found >= 36, "board found in {found} of 40");
    assert!(
        cmp.max_px <= 0.5,
        "every ray up to 90 deg within 0.5 px, got max {} px",
        cmp.max_px
    );
}

#[test]
fn one_direction_slides_bias_the_model_and_opposite_slides_remove_it() {
    // The same poses with long trails, slid one way only: the trails bias every corner the
    // same way, and pairing opposite slides removes most of it.
    let long = SlideOptions {
        leak_tau: 0.15,
        ..SlideOptions::default()
    };
    let one = SlideOptions {
        one_direction: true,
        ..long.clone()
    };
    let (biased, _) = render_and_calibrate(Some(one), 40, 5);
    let (paired, _) = render_and_calibrate(Some(long), 40, 5);
    assert!(
        biased.mean_px > 1.5 * paired.mean_px,
        "one-direction slides: {:.3} px mean; alternating: {:.3} px mean",
        biased.mean_px,
        paired.mean_px
    );
}

/// Corners of `poses` with errors that a view shares (a shift of N(0, 0.15) px and a scale
/// about the board's centre of N(0, 0.002)) over independent N(0, 0.08) px noise.
fn views_with_correlated_errors<R: rand::Rng>(
    cam: &hmdkit::camera::Scaramuzza,
    poses: &[nalgebra::Isometry3<f64>],
    board: &[nalgebra::Point3<f64>],
    rng: &mut R,
) -> Vec<View> {
    let (shift, scale, noise) = (
        Normal::new(0.0, 0.15).unwrap(),
        Normal::new(0.0, 0.002).unwrap(),
        Normal::new(0.0, 0.08).unwrap(),
    );
    poses
        .iter()
        .enumerate()
        .map(|(k, t)| {
            let px: Vec<Point2<f64>> = board
                .iter()
                .map(|p| cam.project(&(t * p).coords).unwrap())
                .collect();
            let c = px
                .iter()
                .fold(nalgebra::Vector2::zeros(), |a, p| a + p.coords)
                / px.len() as f64;
            let (dx, dy, s) = (shift.sample(rng), shift.sample(rng), scale.sample(rng));
            View {
                name: format!("view{k}"),
                corners_px: px
                    .iter()
                    .map(|p| {
                        let q = p.coords + (p.coords - c) * s;
                        Point2::new(q.x + dx + noise.sample(rng), q.y + dy + noise.sample(rng))
                    })
                    .collect(),
            }
        })
        .collect()
}

/// The bootstrap over views predicts the spread of repeated calibrations on independent views
/// when a view's corners err together; the `J'J` figure (independent corners) does not.
#[test]
fn bootstrap_uncertainty_covers_repeated_calibrations() {
    use hmdkit::calib::bootstrap::{RAY_ANGLES_DEG, bootstrap, ray_spread};
    let cam = common::headset();
    let target = common::board6x8();
    let board = target.corners_board();
    let opts = IntrinsicsOptions::default();
    let repeats = 12;
    let mut cams = Vec::new();
    let mut reported = vec![0.0; RAY_ANGLES_DEG.len()];
    let mut jtj_centre = 0.0;
    let mut boot_centre = 0.0;
    for r in 0..repeats {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(100 + r);
        let poses = random_board_poses(&cam, &target, 12, 78.0, &mut rng);
        let views = views_with_correlated_errors(&cam, &poses, &board, &mut rng);
        let cal = calibrate(&views, &board, 640, 480, &opts).unwrap();
        let b = bootstrap(&cal, &views, &board, &opts, 30, r)
            .unwrap()
            .unwrap();
        for (acc, s) in reported.iter_mut().zip(&b.ray_px) {
            *acc += s * s / repeats as f64;
        }
        jtj_centre += cal.std.centre[0].hypot(cal.std.centre[1]) / repeats as f64;
        boot_centre += b.centre[0].hypot(b.centre[1]) / repeats as f64;
        cams.push(cal.camera);
    }
    let (observed, _) = ray_spread(&cams);
    let centres: Vec<[f64; 2]> = cams.iter().map(|c| c.centre).collect();
    let n = centres.len() as f64;
    let m = [
        centres.iter().map(|c| c[0]).sum::<f64>() / n,
        centres.iter().map(|c| c[1]).sum::<f64>() / n,
    ];
    let centre_spread = (centres
        .iter()
        .map(|c| (c[0] - m[0]).powi(2) + (c[1] - m[1]).powi(2))
        .sum::<f64>()
        / (n - 1.0))
        .sqrt();
    eprintln!(
        "centre: observed {centre_spread:.3} px, bootstrap {boot_centre:.3}, J'J {jtj_centre:.3}"
    );
    let (mut num, mut den) = (0.0, 0.0);
    for (i, a) in RAY_ANGLES_DEG.iter().enumerate() {
        let rep = reported[i].sqrt();
        eprintln!(
            "rays at {a:>4.0} deg: observed {:.3} px, bootstrap {rep:.3} px (ratio {:.2})",
            observed[i],
            rep / observed[i]
        );
        num += rep * rep;
        den += observed[i] * observed[i];
    }
    let ratio = (num / den).sqrt();
    eprintln!("over all rays: bootstrap / observed = {ratio:.3}");
    assert!(
        (1.0 / 1.3..=1.3).contains(&ratio),
        "the bootstrap reports {ratio:.2} times the observed spread"
    );
    assert!(
        jtj_centre < 0.8 * centre_spread,
        "J'J {jtj_centre:.3} px was expected to miss the correlated errors ({centre_spread:.3})"
    );
}
