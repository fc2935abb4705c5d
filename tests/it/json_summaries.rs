//! `--json` on the commands that print a summary: one JSON object on stdout, its figures those
//! the command writes to its files.

use crate::cli_errors::{fixture_camera, hmdkit, synth_six_boards, target_path};
use crate::common;
use crate::gt::{camera_arg, gt_args, gt_ee3d, sequence};
use hmdkit::synth::sequence::write_sequence;

/// `intrinsics --json`: one JSON object on stdout and nothing else, its fit statistics those
/// the camera file stores, and the comparison with `--truth` (the camera the boards were
/// rendered through).
#[test]
fn intrinsics_json_summary_matches_the_camera_file() {
    let t = common::tmp();
    let cam = fixture_camera();
    let imgs = t.path().join("imgs");
    synth_six_boards(&imgs);
    let out = t.path().join("cam.yaml");
    let (code, stdout, err) = hmdkit(&[
        "intrinsics",
        "--target",
        &target_path(),
        "--images",
        imgs.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--truth",
        cam.to_str().unwrap(),
        "--bootstrap",
        "0",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("stdout is one JSON object");
    let y: serde_yaml_ng::Value =
        serde_yaml_ng::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let fit = &y["fit"];
    assert_eq!(
        v["fit"]["views_used"].as_u64(),
        fit["views_used"].as_u64(),
        "{stdout}"
    );
    for k in ["rms_reprojection_error_px", "max_reprojection_error_px"] {
        let (a, b) = (v["fit"][k].as_f64().unwrap(), fit[k].as_f64().unwrap());
        assert!((a - b).abs() <= 1e-9 * b.max(1.0), "{k}: {a} vs {b}");
    }
    assert_eq!(v["fit"]["images"].as_array().unwrap().len(), 6);
    assert_eq!(v["camera"].as_str(), out.to_str());
    assert!(std::path::Path::new(v["report"].as_str().unwrap()).is_file());
    let max_px = v["vs_truth"]["max_px"].as_f64().unwrap();
    assert!(max_px > 0.0 && max_px < 0.5, "{max_px}");
    let centre = v["model"]["centre"].as_array().unwrap();
    assert_eq!(centre.len(), 2);
    assert!(v["timings"]["detect_s"].as_f64().unwrap() > 0.0);
    assert!(v["recording"].is_null(), "images, not a recording");
}

/// `bench --json`: the CPU, and each table of the text output as rows of named columns with
/// numbers as numbers; the text output names the CPU on its first line.
#[test]
fn bench_results_as_json_name_the_cpu() {
    let dir = common::tmp();
    let text = common::hmdkit_ok_in(
        dir.path(),
        &[
            "bench",
            "events",
            "--events",
            "200000",
            "--repeats",
            "1",
            "--quiet",
        ],
    );
    assert!(text.starts_with("CPU: "), "{text}");
    let stages: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| stage"))
        .map(|l| l.split('|').nth(1).unwrap().trim())
        .collect();
    for (bench, args) in [
        ("events", &["--events", "200000", "--repeats", "1"][..]),
        ("track", &["--frames", "10", "--repeats", "1"][..]),
    ] {
        let mut a = vec!["bench", bench, "--json"];
        a.extend_from_slice(args);
        let out = common::hmdkit_ok_in(dir.path(), &a);
        let v: serde_json::Value = serde_json::from_str(&out).expect("one JSON object");
        assert_eq!(v["benchmark"], bench);
        assert!(v["cpu"].as_str().unwrap().contains("logical CPUs"), "{v}");
        let table = &v["tables"][0];
        let rows = table["rows"].as_array().unwrap();
        let ratio = "ratio to baseline";
        assert!(
            table["columns"]
                .as_array()
                .unwrap()
                .iter()
                .any(|c| c == ratio)
        );
        assert!(
            rows.iter()
                .all(|r| r[ratio].as_f64().is_some_and(|x| x > 0.0)),
            "{table}"
        );
        assert!(
            rows.iter().any(|r| r[ratio] == 1.0),
            "a baseline row: {table}"
        );
        assert!(
            table["title"].as_str().unwrap().starts_with(bench),
            "{table}"
        );
        if bench == "events" {
            let names: Vec<&str> = rows.iter().map(|r| r["stage"].as_str().unwrap()).collect();
            assert_eq!(names, stages, "the same rows as the text");
        }
    }
}

/// `--json` on every `gt` subcommand: one JSON object on stdout, saying what was written.
#[test]
fn gt_summaries_as_json() {
    let t = common::tmp();
    let root = t.path();
    write_sequence(root, 4, &[]).unwrap();
    let cam = camera_arg();
    let json = |args: &[&str]| -> serde_json::Value {
        let out = common::hmdkit_ok_in(root, args);
        serde_json::from_str(&out).unwrap_or_else(|e| panic!("{args:?}: {e}\n{out}"))
    };
    let mut a = gt_args(&cam, "gt");
    a.push("--json");
    let v = json(&a);
    assert_eq!(v["written"], 4);
    assert_eq!(v["already_there"], 0);
    assert_eq!(v["frames"]["of"], 4);
    assert!(root.join(v["sequence"].as_str().unwrap()).is_file(), "{v}");

    let v = json(&["gt", "merge", "--out", "merged", "gt", "--json"]);
    assert_eq!(v["frames"], 4);
    assert_eq!(sequence(&root.join("merged")).frames.len(), 4);

    let v = json(&["gt", "mcap", "--gt", "gt", "-o", "seq.mcap", "--json"]);
    assert_eq!(v["frames"], 4);
    assert!(root.join("seq.mcap").is_file());

    let out = gt_ee3d(root, "seq01", &["--camera", &cam, "--json"]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}\n{out}"));
    assert_eq!(v["frames"], 4);
    assert_eq!(v["split"], "train");
    assert!(v["events"].is_null());
    assert!(
        root.join("EE3D/seq01/synced_local_pose_gt.pickle")
            .is_file()
    );
}
