//! Camera files: the authors' JSON read unchanged, every format's round trip, bad files.

use crate::common;

use hmdkit::camera::formats::{CameraFormat, CameraMeta, format_camera, parse_camera, read_camera};
use hmdkit::camera::{Camera, CameraModel, Pinhole, Scaramuzza};
use nalgebra::Point2;

/// Largest pixel difference between two models over the image circle (pixels whose ray is
/// within 95 deg of the axis), compared through the rays of the first.
fn max_projection_change(a: &dyn CameraModel, b: &dyn CameraModel) -> f64 {
    let (w, h) = a.image_size();
    let mut worst: f64 = 0.0;
    for v in (0..h).step_by(3) {
        for u in (0..w).step_by(3) {
            let px = Point2::new(u as f64, v as f64);
            let Some(ray) = a.unproject(&px) else {
                continue;
            };
            if hmdkit::camera::off_axis_angle(&ray) > 95f64.to_radians() {
                continue;
            }
            let q = b
                .project(&ray)
                .expect("the converted model images the same ray");
            worst = worst.max((q - px).norm());
        }
    }
    worst
}

fn stretched() -> Scaramuzza {
    let h = common::headset();
    Scaramuzza::new(
        640,
        480,
        [318.7, 242.1],
        [1.003, 0.0021, -0.0014],
        h.poly.clone(),
    )
    .unwrap()
}

#[test]
fn authors_json_reads_unchanged() {
    let cam = common::headset();
    assert_eq!((cam.width, cam.height), (640, 480));
    // The file's centre is MATLAB's 1-based DistortionCenter; hmdkit's is 0-based.
    assert_eq!(
        cam.centre,
        [321.3651091048847 - 1.0, 236.25516320600983 - 1.0]
    );
    assert_eq!(cam.poly.len(), 5);
    assert_eq!(cam.inv_poly.len(), 9);
    // The published inverse polynomial agrees with the direct one (conventions match).
    for off in [0.0f64, 30.0, 60.0, 85.0] {
        let a = off.to_radians();
        let ray = nalgebra::Vector3::new(a.sin() * 0.8, a.sin() * 0.6, a.cos());
        let d = (cam.project(&ray).unwrap() - cam.project_fast(&ray).unwrap()).norm();
        assert!(d < 0.5, "{off} deg: {d} px");
    }
}

#[test]
fn every_format_round_trips_within_0_01_px() {
    for cam in [common::headset(), stretched()] {
        let original = Camera::Scaramuzza(cam.clone());
        for fmt in [
            CameraFormat::Hmdkit,
            CameraFormat::Ocamcalib,
            CameraFormat::OcamJson,
            CameraFormat::Matlab,
        ] {
            let text = format_camera(&original, &CameraMeta::default(), fmt).unwrap();
            let (back, _) = parse_camera(&text, fmt).unwrap();
            let d = max_projection_change(&original, &back);
            assert!(d <= 0.01, "{fmt:?}: {d} px");
            // And back again to hmdkit YAML, through a second format.
            let yaml = format_camera(&back, &CameraMeta::default(), CameraFormat::Hmdkit).unwrap();
            let (again, _) = parse_camera(&yaml, CameraFormat::Hmdkit).unwrap();
            assert!(
                max_projection_change(&original, &again) <= 0.01,
                "{fmt:?} -> yaml"
            );
        }
    }
}

#[test]
fn ocamcalib_text_has_the_toolbox_layout() {
    let cam = common::headset();
    let text = format_camera(
        &Camera::Scaramuzza(cam.clone()),
        &CameraMeta::default(),
        CameraFormat::Ocamcalib,
    )
    .unwrap();
    let rows: Vec<Vec<f64>> = text
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .map(|l| l.split_whitespace().map(|t| t.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 5);
    assert_eq!(rows[0][0] as usize, rows[0].len() - 1);
    assert!(rows[0][1] < 0.0, "a0 < 0 in OCamCalib's convention");
    assert!((rows[0][1] + cam.poly[0]).abs() < 1e-9);
    // Centre: row first, then column, 0-based.
    assert!((rows[2][0] - cam.centre[1]).abs() < 1e-9 && (rows[2][1] - cam.centre[0]).abs() < 1e-9);
    assert_eq!(rows[3], vec![1.0, 0.0, 0.0]);
    assert_eq!(rows[4], vec![480.0, 640.0]);
    // The inverse polynomial is in OCamCalib's theta (scene at -z): odd terms change sign.
    assert_eq!(rows[1][0] as usize, cam.inv_poly.len());
    assert!((rows[1][2] + cam.inv_poly[1]).abs() < 1e-9);
}

/// A MATLAB-style centre in the ocam_python JSON: (321, 241) 1-based is pixel (320, 240)
/// 0-based, where the optical axis must land; written back, the file holds 321 and 241 again.
#[test]
fn ocam_json_centre_is_one_based() {
    let text =
        std::fs::read_to_string(common::root().join("fixtures/cameras/eventego3d-intrinsics.json"))
            .unwrap()
            .replace("\"xc\": 321.3651091048847", "\"xc\": 321.0")
            .replace("\"yc\": 236.25516320600983", "\"yc\": 241.0");
    let (cam, _) = parse_camera(&text, CameraFormat::OcamJson).unwrap();
    let axis = cam.project(&nalgebra::Vector3::new(0.0, 0.0, 1.0)).unwrap();
    assert!(
        (axis.x - 320.0).abs() < 1e-12 && (axis.y - 240.0).abs() < 1e-12,
        "{axis}"
    );
    // A ray 60 deg off-axis to the right lands right of the centre by rho(60 deg).
    let a = 60f64.to_radians();
    let px = cam
        .project(&nalgebra::Vector3::new(a.sin(), 0.0, a.cos()))
        .unwrap();
    assert!((px.y - 240.0).abs() < 1e-9 && px.x > 320.0 + 150.0, "{px}");
    let out = format_camera(&cam, &CameraMeta::default(), CameraFormat::OcamJson).unwrap();
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(
        (v["xc"].as_f64(), v["yc"].as_f64()),
        (Some(321.0), Some(241.0))
    );
    assert_eq!(v["shift_cx"].as_f64(), Some(1.0));
}

#[test]
fn matlab_fields_are_one_based() {
    let cam = common::headset();
    let text = format_camera(
        &Camera::Scaramuzza(cam.clone()),
        &CameraMeta::default(),
        CameraFormat::Matlab,
    )
    .unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert!((v["DistortionCenter"][0].as_f64().unwrap() - (cam.centre[0] + 1.0)).abs() < 1e-12);
    assert_eq!(v["ImageSize"], serde_json::json!([480, 640]));
    assert_eq!(v["MappingCoefficients"].as_array().unwrap().len(), 4);
}

#[test]
fn pinhole_yaml_round_trips() {
    let p = Pinhole::new(
        1920,
        1080,
        [1400.0, 1401.0],
        [960.5, 540.2],
        [-0.2, 0.05, 0.001, -0.0005, 0.01],
    )
    .unwrap();
    let text = format_camera(
        &Camera::Pinhole(p.clone()),
        &CameraMeta::default(),
        CameraFormat::Hmdkit,
    )
    .unwrap();
    assert_eq!(
        parse_camera(&text, CameraFormat::Hmdkit).unwrap().0,
        Camera::Pinhole(p)
    );
}

#[test]
fn truncated_calib_results_is_rejected_with_what_is_missing() {
    let cam = common::headset();
    let text = format_camera(
        &Camera::Scaramuzza(cam),
        &CameraMeta::default(),
        CameraFormat::Ocamcalib,
    )
    .unwrap();
    let cut = &text[..text.find("#affine").unwrap()];
    let err = format!(
        "{:#}",
        parse_camera(cut, CameraFormat::Ocamcalib).unwrap_err()
    );
    assert!(err.contains("truncated") && err.contains("affine"), "{err}");
    // A coefficient line cut short: drop the last inverse-polynomial coefficient.
    let short: String = text
        .lines()
        .map(|l| {
            if l.starts_with("9 ") {
                l.rsplit_once(' ').unwrap().0.to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let err = format!(
        "{:#}",
        parse_camera(&short, CameraFormat::Ocamcalib).unwrap_err()
    );
    assert!(err.contains("announces"), "{err}");
}

#[test]
fn non_finite_numbers_are_rejected() {
    let dir = common::tmp();
    let p = dir.path().join("bad.json");
    let text =
        std::fs::read_to_string(common::root().join("fixtures/cameras/eventego3d-intrinsics.json"))
            .unwrap();
    // JSON has no NaN literal; a huge exponent overflows to infinity.
    std::fs::write(
        &p,
        text.replace("\"xc\": 321.3651091048847", "\"xc\": 1e999"),
    )
    .unwrap();
    let err = format!("{:#}", read_camera(&p, None).unwrap_err());
    assert!(err.contains("bad.json"), "{err}");
    let y = dir.path().join("bad.yaml");
    let cam = Camera::Scaramuzza(common::headset());
    let yaml = format_camera(&cam, &CameraMeta::default(), CameraFormat::Hmdkit).unwrap();
    let centre_line = yaml.lines().position(|l| l.contains("centre:")).unwrap();
    let mut lines: Vec<String> = yaml.lines().map(String::from).collect();
    lines[centre_line + 1] = lines[centre_line + 1]
        .replace(|c: char| c.is_ascii_digit() || c == '.', "")
        .replace("- ", "- .nan");
    std::fs::write(&y, lines.join("\n")).unwrap();
    let err = format!("{:#}", read_camera(&y, None).unwrap_err());
    assert!(
        err.contains("bad.yaml") && err.contains("non-finite"),
        "{err}"
    );
}

/// A sync file as a spreadsheet saves it (byte-order mark, header, CRLF, blank line) reads as
/// the plain one; a row of one cell is named by its line.
#[test]
fn sync_files_from_spreadsheets_read_as_plain_ones() {
    use hmdkit::gt::sequence::Alignment;
    let d = common::tmp();
    let plain = d.path().join("plain.csv");
    std::fs::write(&plain, "0,10\n1,12\n2,13\n").unwrap();
    let sheet = d.path().join("sheet.csv");
    std::fs::write(
        &sheet,
        "\u{feff}\"trajectory_frame\",\"mocap_frame\"\r\n0,10\r\n\r\n1,12\r\n2,13\r\n",
    )
    .unwrap();
    let (Alignment::Sync(a), Alignment::Sync(b)) = (
        Alignment::read_sync(&plain).unwrap(),
        Alignment::read_sync(&sheet).unwrap(),
    ) else {
        panic!("sync files give a sync alignment");
    };
    assert_eq!(a, b);
    assert_eq!(a.len(), 3);
    std::fs::write(&sheet, "0,10\n1\n").unwrap();
    let e = format!("{:#}", Alignment::read_sync(&sheet).unwrap_err());
    assert!(
        e.contains("line 2: expected trajectory_frame,mocap_frame"),
        "{e}"
    );
}
