//! Intrinsic calibration against synthetic truth: the authors' headset camera, boards
//! reaching beyond 85 deg off-axis.

use crate::common;

use hmdkit::calib::intrinsics::View;
use hmdkit::calib::pipeline::calibrate_folder;
use hmdkit::calib::{IntrinsicsOptions, calibrate, compare_models};
use hmdkit::camera::{Camera, CameraModel, off_axis_angle};
use hmdkit::synth::events::SlideOptions;
use hmdkit::synth::{
    BoardSetOptions, BoardSetTruth, RenderOptions, random_board_poses, write_board_set,
};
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
            board_m: None,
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

/// Render a board set of the 6x8 board through the authors' headset camera into `dir`.
fn write_headset_set(opts: &BoardSetOptions, dir: &std::path::Path) -> BoardSetTruth {
    let camera = Camera::Scaramuzza(common::headset());
    write_board_set(&camera, &common::board6x8(), opts, dir, true).unwrap()
}

/// Render `count` views (from events when `events` is given) into a temporary folder.
fn render_set(events: Option<SlideOptions>, count: usize, seed: u64) -> tempfile::TempDir {
    let dir = common::tmp();
    let opts = BoardSetOptions {
        count,
        seed,
        max_off_axis_deg: 78.0,
        render: RenderOptions::default(),
        from_events: events,
        poses: None,
        close_ups: 0,
    };
    write_headset_set(&opts, dir.path());
    dir
}

/// Calibrate a folder rendered by [`render_set`] (with the trail fit when `trails`) and
/// compare the model with the truth: the comparison and the views found.
fn calibrate_set(dir: &std::path::Path, trails: bool) -> (hmdkit::calib::ModelComparison, usize) {
    let cam = common::headset();
    let target = common::board6x8();
    let (det, cal) = calibrate_folder(
        dir,
        &target,
        &IntrinsicsOptions {
            bootstrap_resamples: 0,
            trail_fit: trails,
            // As `hmdkit intrinsics` runs: the second look on plain images only.
            second_look: !trails,
            ..IntrinsicsOptions::default()
        },
        None,
        true,
    )
    .unwrap();
    let cmp = compare_models(&cam, &cal.camera, 90.0).unwrap();
    eprintln!(
        "trails {trails}: found {} of {}; mean {:.4} px rms {:.4} px; vs truth {cmp:?}",
        det.views.len(),
        det.status.len(),
        cal.mean_error_px,
        cal.rms_error_px
    );
    (cmp, det.views.len())
}

#[test]
fn rendered_boards_with_own_detection_recover_the_headset_model() {
    let dir = render_set(None, 40, 3);
    let (cmp, found) = calibrate_set(dir.path(), false);
    assert!(found >= 38, "board found in {found} of 40");
    assert!(cmp.max_px <= 0.3, "max {} px", cmp.max_px);
    assert!(cmp.mean_px <= 0.15, "mean {} px", cmp.mean_px);
}

#[test]
fn frames_from_event_slides_recover_the_headset_model() {
    // Alternating slides, the default lag: the trail fit puts every ray within 0.3 px.
    let dir = render_set(Some(SlideOptions::default()), 40, 5);
    let (cmp, found) = calibrate_set(dir.path(), true);
    assert!(found >= 36, "board found in {found} of 40");
    assert!(
        cmp.max_px <= 0.3 && cmp.mean_px <= 0.12,
        "every ray up to 90 deg within 0.3 px, mean within 0.12: got {cmp:?}"
    );
}

#[test]
fn the_trail_fit_removes_the_bias_of_one_direction_slides() {
    // Long trails, every view slid the same way: `cornerSubPix` corners bias the model by
    // more than half a pixel; the trail fit brings every ray within 0.3 px.
    let one = SlideOptions {
        leak_tau: 0.15,
        one_direction: true,
        ..SlideOptions::default()
    };
    let dir = render_set(Some(one), 40, 5);
    let (biased, _) = calibrate_set(dir.path(), false);
    let (fitted, found) = calibrate_set(dir.path(), true);
    assert!(found >= 30, "board found in {found} of 40");
    assert!(
        biased.max_px > 0.5,
        "without the trail fit the model is biased: {biased:?}"
    );
    assert!(
        fitted.max_px <= 0.3 && fitted.mean_px <= 0.12,
        "with the trail fit every ray within 0.3 px, mean within 0.12: {fitted:?}"
    );
}

/// The trail fit on frames from differently configured simulations (lag, threshold, slide
/// length, direction pattern), each against `cornerSubPix`: the figures of docs/benchmarks.md.
/// Slow (about a minute per setting on two cores), so run by hand:
/// `cargo test --test it -- --ignored trail_fit_across --nocapture`.
#[test]
#[ignore]
fn trail_fit_across_simulator_settings() {
    let settings: Vec<(&str, SlideOptions)> = vec![
        ("default, alternating", SlideOptions::default()),
        (
            "default, one direction",
            SlideOptions {
                one_direction: true,
                ..SlideOptions::default()
            },
        ),
        (
            "lag 0.15, alternating",
            SlideOptions {
                leak_tau: 0.15,
                ..SlideOptions::default()
            },
        ),
        (
            "lag 0.15, one direction",
            SlideOptions {
                leak_tau: 0.15,
                one_direction: true,
                ..SlideOptions::default()
            },
        ),
        (
            "threshold 0.2, 1-square slides, lag 0.12, one direction",
            SlideOptions {
                threshold: 0.2,
                slide_squares: 1.0,
                leak_tau: 0.12,
                one_direction: true,
                ..SlideOptions::default()
            },
        ),
        (
            "threshold 0.08, 2-square slides, lag 0.05, 48 sub-frames, alternating",
            SlideOptions {
                threshold: 0.08,
                slide_squares: 2.0,
                leak_tau: 0.05,
                sub_frames: 48,
                ..SlideOptions::default()
            },
        ),
    ];
    for (name, s) in settings {
        let dir = render_set(Some(s), 40, 5);
        let (plain, n0) = calibrate_set(dir.path(), false);
        let (fit, n1) = calibrate_set(dir.path(), true);
        println!(
            "| {name} | {n0} / {n1} | {:.3} / {:.3} | {:.3} / {:.3} |",
            plain.mean_px, plain.max_px, fit.mean_px, fit.max_px
        );
    }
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
                board_m: None,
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

/// What the detectors find on a rendered set of whole boards and close-ups with the board
/// partly outside the image.
struct CloseUpSet {
    dir: tempfile::TempDir,
    parts: usize,
    part_err: Vec<f64>,
    whole_err: Vec<f64>,
}

/// Render `n_whole` whole boards and `n_close` close-ups with `render` and `seed` and check
/// each image against the truth: no detector finds the whole board in a close-up, the part
/// found is wired as the board is.
fn close_up_set(render: RenderOptions, seed: u64, n_whole: usize, n_close: usize) -> CloseUpSet {
    use hmdkit::synth::random_close_up_poses;
    use hmdkit::target::detect::{Detector, detect_board};
    use hmdkit::target::part::detect_board_or_part;
    use rayon::prelude::*;
    let cam = common::headset();
    let target = common::board6x8();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let whole = random_board_poses(&cam, &target, n_whole, 78.0, &mut rng);
    let close = random_close_up_poses(&cam, &target, n_close, 20, &mut rng);
    assert_eq!(close.len(), n_close);
    let dir = common::tmp();
    let opts = BoardSetOptions {
        count: n_whole + n_close,
        seed,
        max_off_axis_deg: 78.0,
        render,
        from_events: None,
        poses: Some([whole, close].concat()),
        close_ups: 0,
    };
    let truth = write_headset_set(&opts, dir.path());
    let found: Vec<_> = truth
        .views
        .par_iter()
        .enumerate()
        .map(|(k, t)| {
            let img = hmdkit::imageio::read_gray(&dir.path().join(&t.image)).unwrap();
            // A close-up's part comes from `SbPart` only where no detector found the whole
            // board (`detect_board_or_part` tries the whole first).
            if k < n_whole {
                detect_board(&img, &target).unwrap()
            } else {
                detect_board_or_part(&img, &target).unwrap()
            }
        })
        .collect();
    let (mut whole_err, mut part_err, mut parts) = (Vec::new(), Vec::new(), 0);
    for (k, (t, d)) in truth.views.iter().zip(found).enumerate() {
        let Some(d) = d else { continue };
        let (errs, wired) = common::errors_to_truth(&d.corners, d.grid, &t.corners_px, 8);
        assert!(
            wired,
            "{}: the grid found is not wired as the board",
            t.image
        );
        if k < n_whole {
            whole_err.extend(errs);
        } else {
            assert_eq!(d.detector, Detector::SbPart, "{}", t.image);
            assert!(d.corners.len() >= 12 && d.corners.len() < 48);
            assert_eq!(d.corners.len(), d.grid.0 * d.grid.1);
            parts += 1;
            part_err.extend(errs);
        }
    }
    eprintln!(
        "parts found in {parts} of {n_close} close-ups; corners vs truth: parts {:.3} px mean ({:.1} % within 1 px), whole boards {:.3} px ({:.1} %)",
        mean_of(&part_err),
        100.0 * within_1px(&part_err),
        mean_of(&whole_err),
        100.0 * within_1px(&whole_err)
    );
    CloseUpSet {
        dir,
        parts,
        part_err,
        whole_err,
    }
}

fn mean_of(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn within_1px(v: &[f64]) -> f64 {
    v.iter().filter(|e| **e <= 1.0).count() as f64 / v.len() as f64
}

/// Close-ups with the board partly outside the image: no detector finds the whole board,
/// the part detector finds the largest rectangular part with corners as accurate as a whole
/// board's, and a calibration that uses them stays within the bounds of whole boards.
#[test]
fn close_ups_with_part_of_the_board_are_found_and_used() {
    use hmdkit::calib::pipeline::list_images;
    use hmdkit::target::detect::Detector;
    let cam = common::headset();
    let target = common::board6x8();
    let set = close_up_set(RenderOptions::default(), 21, 16, 16);
    let (dir, parts) = (&set.dir, set.parts);
    assert!(parts >= 12, "parts found in {parts} of 16 close-ups");
    // Parts lie near the image's edge, where squares are small and curved: as accurate as
    // whole boards within a third, and none astray.
    let (part, whole) = (mean_of(&set.part_err), mean_of(&set.whole_err));
    assert!(
        part <= 0.1 && part <= 1.35 * whole,
        "part corners {part:.3} px mean, whole boards {whole:.3}"
    );
    assert!(within_1px(&set.part_err) >= 0.99);

    // The folder, with and without parts.
    let files = list_images(dir.path()).unwrap();
    let det = common::detect_with_parts(&files, &target);
    let named: Vec<_> = det
        .status
        .iter()
        .filter(|s| s.detector == Some(Detector::SbPart))
        .collect();
    assert_eq!(
        named.len(),
        parts,
        "each part is reported as found by sb_part"
    );
    assert!(
        named
            .iter()
            .all(|s| s.grid.unwrap()[0] * s.grid.unwrap()[1] < 48)
    );
    let calibrate_with = |board_parts: bool| {
        let o = IntrinsicsOptions {
            bootstrap_resamples: 0,
            board_parts,
            ..IntrinsicsOptions::default()
        };
        let (det, cal) = calibrate_folder(dir.path(), &target, &o, None, true).unwrap();
        let cmp = compare_models(&cam, &cal.camera, 90.0).unwrap();
        eprintln!(
            "board_parts {board_parts}: {} views, residual {:.3} px mean; vs truth {:.3} / {:.3} px mean / max",
            det.views.len(),
            cal.mean_error_px,
            cmp.mean_px,
            cmp.max_px
        );
        // Views the first look found: the second look may add more of either kind.
        let again = det.status.iter().filter(|s| s.second_look).count();
        (det.views.len(), det.views.len() - again, cal, cmp)
    };
    let (n_with, first_with, cal, with) = calibrate_with(true);
    let (_, first_without, _, without) = calibrate_with(false);
    assert_eq!(first_with, first_without + parts);
    assert!(cal.views.iter().filter(|v| v.used).count() >= n_with - 2);
    assert!(with.max_px <= 0.3 && with.mean_px <= 0.12, "{with:?}");
    assert!(without.max_px <= 0.3, "{without:?}");
    // The parts reach the edge of the field that whole boards leave out.
    assert!(
        with.max_px < without.max_px,
        "with parts {:.3} px max, without {:.3}",
        with.max_px,
        without.max_px
    );
}

/// The same on a second render configuration: more blur and noise, less contrast, a brighter
/// background, other poses.
#[test]
fn parts_of_boards_on_a_blurred_noisy_low_contrast_render() {
    let render = RenderOptions {
        blur_sigma_px: 1.3,
        noise_sigma: 0.03,
        black: 0.3,
        white: 0.75,
        background: 0.6,
        ..RenderOptions::default()
    };
    let set = close_up_set(render, 8, 6, 10);
    // Low contrast and blur cost detections, whole boards as well: 8 of 10 found (6 before
    // a seed trimmed to two lines could grow back).
    assert!(
        set.parts >= 7,
        "parts found in {} of 10 close-ups",
        set.parts
    );
    let part = mean_of(&set.part_err);
    let whole = mean_of(&set.whole_err);
    assert!(
        part <= 0.2 && part <= 1.35 * whole,
        "part corners {part:.3} px mean, whole boards {whole:.3}"
    );
    assert!(within_1px(&set.part_err) >= 0.99);
}
