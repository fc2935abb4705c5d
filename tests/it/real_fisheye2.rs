//! The real >180 deg fisheye images of ../shared/data/fisheye2 (needs the shared data).
//! Reference (independent py-OCamCalib run): 14 of 15 found, mean 0.192 px, RMS 0.289 px,
//! centre (384.10, 239.60).

use crate::common;

use hmdkit::calib::IntrinsicsOptions;
use hmdkit::calib::pipeline::calibrate_folder;

#[test]
fn fisheye2_matches_or_beats_the_independent_calibration() {
    let Some(dir) = common::shared_data("fisheye2") else {
        return;
    };
    let (det, cal) = calibrate_folder(
        &dir,
        &common::board6x8(),
        &IntrinsicsOptions::default(),
        None,
        true,
    )
    .unwrap();
    eprintln!(
        "found {} of {}; kept corners: mean {:.4} RMS {:.4}; all corners: mean {:.4} RMS {:.4}; centre {:?}",
        det.views.len(),
        det.status.len(),
        cal.mean_error_px,
        cal.rms_error_px,
        cal.mean_error_all_px,
        cal.rms_error_all_px,
        cal.camera.centre
    );
    assert_eq!(det.status.len(), 15);
    // Every image, including the close-ups where SB fails and the classic detector wins.
    assert_eq!(
        det.views.len(),
        15,
        "board found in {} of 15",
        det.views.len()
    );
    assert!(cal.views.iter().filter(|v| v.used).count() >= 14);
    // Over every corner of the used views (as the reference counts them), and over the kept ones.
    assert!(
        cal.mean_error_all_px <= 0.192 && cal.rms_error_all_px <= 0.289,
        "{} / {}",
        cal.mean_error_all_px,
        cal.rms_error_all_px
    );
    assert!(cal.mean_error_px <= 0.20 && cal.rms_error_px <= 0.30);
    let c = cal.camera.centre;
    let d = (c[0] - 384.10).hypot(c[1] - 239.60);
    assert!(d <= 1.5, "centre {c:?} is {d:.2} px from the reference");
}

/// Real images: two calibrations on disjoint halves of the 15 views differ, ray by ray, by
/// about what their bootstraps report (the difference of two independent calibrations has the
/// variance `sigma_a^2 + sigma_b^2`), over several random splits.
#[test]
fn fisheye2_bootstrap_matches_disjoint_halves() {
    use hmdkit::calib::bootstrap::{RAY_ANGLES_DEG, bootstrap, probe_rays};
    use hmdkit::calib::calibrate;
    use hmdkit::camera::CameraModel;
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    let Some((_, files)) = common::fisheye2_images() else {
        return;
    };
    let target = common::board6x8();
    let board = target.corners_board();
    let det = common::detect_with_parts(&files, &target);
    assert_eq!(det.views.len(), 15);
    let opts = IntrinsicsOptions::default();
    let rays = probe_rays();
    let (mut diff2, mut pred2, mut n) = (0.0, 0.0, 0usize);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    for split in 0..6 {
        let mut idx: Vec<usize> = (0..15).collect();
        idx.shuffle(&mut rng);
        let halves = [&idx[..7], &idx[7..]];
        let mut fits = Vec::new();
        for h in halves {
            let views: Vec<_> = h.iter().map(|&i| det.views[i].clone()).collect();
            let cal = calibrate(&views, &board, det.width, det.height, &opts).unwrap();
            let b = bootstrap(&cal, &views, &board, &opts, 30, split)
                .unwrap()
                .unwrap();
            fits.push((cal, b));
        }
        let (a, b) = (&fits[0], &fits[1]);
        for (i, r) in &rays {
            // The rays the images cover: the boards reach about 100 deg off-axis.
            if RAY_ANGLES_DEG[*i] > 85.0 {
                continue;
            }
            let (Some(pa), Some(pb)) = (a.0.camera.project(r), b.0.camera.project(r)) else {
                continue;
            };
            diff2 += (pa - pb).norm_squared();
            pred2 += a.1.ray_px[*i].powi(2) + b.1.ray_px[*i].powi(2);
            n += 1;
        }
    }
    let (observed, predicted) = ((diff2 / n as f64).sqrt(), (pred2 / n as f64).sqrt());
    eprintln!(
        "disjoint halves: rays differ by {observed:.3} px RMS; bootstraps predict {predicted:.3} px (ratio {:.2})",
        predicted / observed
    );
    assert!(
        (1.0 / 1.3..=1.3).contains(&(predicted / observed)),
        "bootstrap predicts {predicted:.3} px, halves differ by {observed:.3} px"
    );
}

/// Real images cut through the board (the image cropped left of the board's middle, as a
/// close-up past the image's edge shows it): the part detector finds a part in most, wired as
/// the board is, its corners where the whole board's detection puts them.
#[test]
fn parts_of_real_boards_agree_with_the_whole_board() {
    use hmdkit::target::detect::{Detector, detect_board};
    use hmdkit::target::part::detect_board_or_part;
    use rayon::prelude::*;
    let Some((_, files)) = common::fisheye2_images() else {
        return;
    };
    let target = common::board6x8();
    let results: Vec<_> = files
        .par_iter()
        .map(|f| {
            let img = hmdkit::imageio::read_gray(f).unwrap();
            let whole = detect_board(&img, &target).unwrap()?;
            // The crop keeps the left half of the board and a little more.
            let mid = whole.corners.iter().map(|p| p.x).sum::<f64>() / whole.corners.len() as f64;
            let cut = img.crop(0, 0, mid.round() as u32, img.height);
            let part = detect_board_or_part(&cut, &target).unwrap();
            Some((f.clone(), whole, part))
        })
        .collect();
    let (mut found, mut errs) = (0, Vec::new());
    for (f, whole, part) in results.into_iter().flatten() {
        let Some(part) = part else {
            eprintln!("{}: no part found", f.display());
            continue;
        };
        assert_eq!(part.detector, Detector::SbPart, "{}", f.display());
        assert!(part.corners.len() < 48, "{}", f.display());
        let truth: Vec<_> = whole.corners.iter().map(|p| Some([p.x, p.y])).collect();
        let (e, wired) = common::errors_to_truth(&part.corners, part.grid, &truth, 8);
        assert!(wired, "{}: the part is not wired as the board", f.display());
        let max = e.iter().copied().fold(0.0, f64::max);
        eprintln!(
            "{}: part {}x{}, {:.3} px mean / {max:.3} max from the whole board's corners",
            f.display(),
            part.grid.0,
            part.grid.1,
            e.iter().sum::<f64>() / e.len() as f64
        );
        found += 1;
        errs.extend(e);
    }
    let mean = errs.iter().sum::<f64>() / errs.len().max(1) as f64;
    let max = errs.iter().copied().fold(0.0, f64::max);
    eprintln!("parts found in {found} of 15 cut images; {mean:.3} px mean, {max:.3} max");
    // Found in 7 (5 before the corners were tested along the grid's own axes); on the others
    // SB's seed is refused or does not grow to 12 corners (docs/intrinsics.md).
    assert!(found >= 6, "parts found in {found} of 15 cut images");
    assert!(
        mean <= 0.02 && max <= 0.1,
        "{mean:.3} px mean, {max:.3} max"
    );
}

/// A detection depends on its image only: not on which images were detected before it on the
/// same thread (SB draws from OpenCV's per-thread random generator), so a folder gives the
/// same corners whatever order rayon hands its images out in.
#[test]
fn detections_do_not_depend_on_what_ran_before() {
    use hmdkit::target::part::detect_board_or_part;
    use rayon::prelude::*;
    let Some((_, files)) = common::fisheye2_images() else {
        return;
    };
    let target = common::board6x8();
    // Cut images: where the whole board is not found, SB is run again for a part.
    let mut imgs = Vec::new();
    for f in &files {
        let img = hmdkit::imageio::read_gray(f).unwrap();
        imgs.push(img.crop(0, 0, img.width / 2, img.height));
        imgs.push(img.crop(img.width / 4, 0, img.width / 2, img.height));
    }
    let detect = |i: &hmdkit::imageio::GrayImage| {
        detect_board_or_part(i, &target)
            .unwrap()
            .map(|d| (d.grid, d.corners))
    };
    // As a folder is detected: images spread over a pool of threads, each thread's history
    // different from run to run.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(4)
        .build()
        .unwrap();
    let run = || -> Vec<_> { pool.install(|| imgs.par_iter().map(detect).collect()) };
    let first = run();
    let differ: usize = (0..3)
        .map(|_| {
            let again = run();
            (0..imgs.len()).filter(|&k| first[k] != again[k]).count()
        })
        .sum();
    let found = first.iter().filter(|d| d.is_some()).count();
    eprintln!(
        "{found} of {} cut images found; {differ} differ between runs",
        imgs.len()
    );
    assert!(found >= 10);
    assert_eq!(differ, 0, "detections changed between runs");
}

/// Real, sharp images: the trail fit of `intrinsics --trails` finds no trail where there is
/// none (at most 0.06 of a square per axis; the simulated E2VID frames of
/// `intrinsics_synthetic` show 0.2-0.26), and a calibration on its corners stays as good as
/// the reference.
#[test]
fn the_trail_fit_finds_no_trail_on_sharp_real_images() {
    let Some((dir, files)) = common::fisheye2_images() else {
        return;
    };
    let target = common::board6x8();
    for f in &files {
        let img = hmdkit::imageio::read_gray(f).unwrap();
        let Some(d) = hmdkit::target::detect::detect_board(&img, &target).unwrap() else {
            continue;
        };
        let (rows, cols) = d.grid;
        let (_, trail) = hmdkit::target::board_frame::refine_with_trail(
            &img, &d.corners, rows, cols, true, None,
        )
        .unwrap();
        let t = trail.unwrap_or_else(|| panic!("{}: no trail fitted", f.display()));
        assert!(
            t.w[0].abs() <= 0.06 && t.w[1].abs() <= 0.06,
            "{}: trail {:?}",
            f.display(),
            t
        );
    }
    let (det, cal) = calibrate_folder(
        &dir,
        &target,
        &IntrinsicsOptions {
            bootstrap_resamples: 0,
            trail_fit: true,
            ..IntrinsicsOptions::default()
        },
        None,
        true,
    )
    .unwrap();
    eprintln!(
        "with the trail fit: found {}; kept corners mean {:.4} RMS {:.4}; all corners mean {:.4} RMS {:.4}",
        det.views.len(),
        cal.mean_error_px,
        cal.rms_error_px,
        cal.mean_error_all_px,
        cal.rms_error_all_px
    );
    assert_eq!(det.views.len(), 15);
    assert!(
        cal.mean_error_all_px <= 0.192 && cal.rms_error_all_px <= 0.289,
        "{} / {}",
        cal.mean_error_all_px,
        cal.rms_error_all_px
    );
}
