//! The HTML calibration report, rendered by headless Chromium: the page renders, and the
//! figures on it are the camera file's.

use crate::common;

/// Chromium's binary, or `None` (with a loud SKIPPED line) where it is not installed
/// (`tools/install-deps.sh --tests` installs it).
fn chromium() -> Option<String> {
    for b in ["chromium", "chromium-browser", "google-chrome"] {
        let ok = std::process::Command::new(b)
            .arg("--version")
            .output()
            .is_ok_and(|o| o.status.success());
        if ok {
            return Some(b.to_string());
        }
    }
    eprintln!(
        "\n*** SKIPPED: no headless Chromium (chromium, chromium-browser, google-chrome); \
         `bash tools/install-deps.sh --tests` installs it ***\n"
    );
    println!("SKIPPED: no Chromium");
    None
}

/// Run headless Chromium on `url` with `args`; stdout.
fn headless(chromium: &str, dir: &std::path::Path, args: &[&str], url: &str) -> String {
    let out = std::process::Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--no-first-run",
            "--hide-scrollbars",
        ])
        .arg(format!("--user-data-dir={}", dir.join("profile").display()))
        .args(args)
        .arg(url)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "chromium failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The text of the element with `id` in `dom`.
fn by_id<'a>(dom: &'a str, id: &str) -> &'a str {
    let key = format!("id=\"{id}\">");
    let at = dom
        .find(&key)
        .unwrap_or_else(|| panic!("no element {id} on the page"))
        + key.len();
    &dom[at..at + dom[at..].find('<').unwrap()]
}

#[test]
fn the_html_report_renders_in_chromium_and_shows_the_camera_files_figures() {
    let Some(chromium) = chromium() else {
        return;
    };
    let dir = common::tmp();
    let d = dir.path();
    let root = common::root();
    let camera = root.join("fixtures/cameras/eventego3d-intrinsics.json");
    let target = root.join("calib_targets/fisheye2-6x8-117mm.yaml");
    let (camera, target) = (camera.to_str().unwrap(), target.to_str().unwrap());
    common::hmdkit_ok_in(
        d,
        &[
            "synth", "board", "--camera", camera, "--target", target, "--count", "12", "--seed",
            "4", "--out", "frames", "--quiet",
        ],
    );
    common::hmdkit_ok_in(
        d,
        &[
            "intrinsics",
            "--images",
            "frames",
            "--target",
            target,
            "--bootstrap",
            "8",
            "-o",
            "cam.yaml",
            "--quiet",
        ],
    );
    let html = d.join("cam_report.html");
    assert!(html.is_file(), "no HTML report beside the PNG");
    assert!(d.join("cam_report.png").is_file());
    let url = format!("file://{}", html.display());

    // The page as the browser parsed it.
    let dom = headless(&chromium, d, &["--dump-dom"], &url);
    let yaml: serde_yaml_ng::Value =
        serde_yaml_ng::from_str(&std::fs::read_to_string(d.join("cam.yaml")).unwrap()).unwrap();
    let fit = &yaml["fit"];
    let num = |id: &str| -> f64 { by_id(&dom, id).trim().parse().unwrap() };
    let close = |id: &str, v: f64| {
        assert!(
            (num(id) - v).abs() <= 1e-6 * v.abs().max(1.0),
            "{id}: page {} against {v} in the camera file",
            num(id)
        )
    };
    close(
        "mean_px",
        fit["mean_reprojection_error_px"].as_f64().unwrap(),
    );
    close("rms_px", fit["rms_reprojection_error_px"].as_f64().unwrap());
    close("max_px", fit["max_reprojection_error_px"].as_f64().unwrap());
    close("corners_used", fit["corners_used"].as_f64().unwrap());
    close(
        "corners_rejected",
        fit["corners_rejected"].as_f64().unwrap(),
    );
    close("views_used", fit["views_used"].as_f64().unwrap());
    let centre = &yaml["scaramuzza"]["centre"];
    close("centre_u", centre[0].as_f64().unwrap());
    close("centre_v", centre[1].as_f64().unwrap());
    let rays = fit["std_dev_bootstrap"]["ray_px"].as_sequence().unwrap();
    for (i, r) in rays.iter().enumerate() {
        let (page, file) = (num(&format!("ray_sigma_{i}")), r.as_f64().unwrap());
        assert!(
            (page - file).abs() <= 5e-5,
            "ray {i}: {page} against {file}"
        );
    }
    // Three plots; every image named on the per-image chart and in the table; axes with units.
    assert_eq!(dom.matches("<svg").count(), 3, "three plots");
    for v in fit["views"].as_sequence().unwrap() {
        let name = v["name"].as_str().unwrap();
        assert!(
            dom.matches(name).count() >= 2,
            "{name} named on the chart and in the table"
        );
    }
    for unit in [
        "reprojection error (px)",
        "du (px)",
        "dv (px)",
        "u (px)",
        "v (px)",
    ] {
        assert!(dom.contains(unit), "axis '{unit}'");
    }

    // And it renders: a screenshot with the plots' colours in it.
    let shot = d.join("shot.png");
    headless(
        &chromium,
        d,
        &[
            &format!("--screenshot={}", shot.display()),
            "--window-size=1300,2200",
        ],
        &url,
    );
    let img =
        opencv::imgcodecs::imread(shot.to_str().unwrap(), opencv::imgcodecs::IMREAD_COLOR).unwrap();
    use opencv::prelude::*;
    assert!(img.rows() > 0, "no screenshot");
    let px = img.data_bytes().unwrap();
    let blue = px
        .chunks(3)
        .filter(|c| c[0] > 150 && c[2] < 80 && c[1] < 130)
        .count();
    assert!(
        blue > 500,
        "the screenshot shows {blue} pixels of the plots' blue"
    );
}
