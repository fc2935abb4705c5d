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
