//! The real >180 deg fisheye images of ../shared/data/fisheye2 (needs the shared data).
//! Reference (independent py-OCamCalib run): 14 of 15 found, mean 0.192 px, RMS 0.289 px,
//! centre (384.10, 239.60).

mod common;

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
    let Some(dir) = common::shared_data("fisheye2") else {
        return;
    };
    let target = common::board6x8();
    let board = target.corners_board();
    let files = hmdkit::calib::pipeline::list_images(&dir).unwrap();
    let det = hmdkit::calib::pipeline::detect_folder(&files, &target, None, true, true).unwrap();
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
