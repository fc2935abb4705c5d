//! Bad input gets a clear message naming the file, a non-zero exit, no panic, and no output.

use crate::common;

use std::path::Path;
use std::process::Command;

use hmdkit::camera::Camera;
use hmdkit::imageio::{GrayImage, write_png};
use hmdkit::synth::board::{RayCache, render_board};
use hmdkit::synth::{BoardSetOptions, RenderOptions, write_board_set};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;

pub(crate) fn hmdkit(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_hmdkit"))
        .args(args)
        .output()
        .unwrap();
    let code = out.status.code().unwrap_or(-1);
    (
        code,
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The bundled camera file of the authors' headset.
pub(crate) fn fixture_camera() -> std::path::PathBuf {
    common::root().join("fixtures/cameras/eventego3d-intrinsics.json")
}

/// `hmdkit camera convert` of the fixture camera into `dest`.
pub(crate) fn convert(src: &Path, dest: &Path) -> (i32, String, String) {
    hmdkit(&[
        "camera",
        "convert",
        src.to_str().unwrap(),
        dest.to_str().unwrap(),
    ])
}

pub(crate) fn convert_fixture(dest: &Path) -> (i32, String, String) {
    convert(&fixture_camera(), dest)
}

/// `camera convert src dest` fails naming `src`'s file and `what`, and writes nothing.
pub(crate) fn convert_fails(src: &Path, dest: &Path, what: &str) {
    let (code, _, err) = convert(src, dest);
    assert_ne!(code, 0);
    let name = src.file_name().unwrap().to_str().unwrap();
    assert!(err.contains(name) && err.contains(what), "{err}");
    assert!(!dest.exists());
}

pub(crate) fn target_path() -> String {
    common::root()
        .join("calib_targets/fisheye2-6x8-117mm.yaml")
        .display()
        .to_string()
}

/// `hmdkit intrinsics` of `images` into `out` with the fisheye2 target.
pub(crate) fn intrinsics(images: &Path, out: &Path) -> (i32, String, String) {
    hmdkit(&[
        "intrinsics",
        "--quiet",
        "--target",
        &target_path(),
        "--images",
        images.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ])
}

/// Run `intrinsics` on `images` and check it fails cleanly with `needle` in the message.
pub(crate) fn intrinsics_fails(images: &Path, needle: &str) {
    let out = images.parent().unwrap().join("out_cam.yaml");
    let (code, _, err) = intrinsics(images, &out);
    assert_ne!(code, 0);
    assert!(err.starts_with("error: "), "{err}");
    assert!(
        !err.contains("panicked") && !err.contains("backtrace"),
        "{err}"
    );
    assert!(err.contains(needle), "expected '{needle}' in: {err}");
    assert!(!out.exists(), "no output on failure");
    assert!(!images.parent().unwrap().join("out_cam_report.png").exists());
}

pub(crate) fn render_set(dir: &Path, count: usize) {
    let opts = BoardSetOptions {
        count,
        seed: 2,
        max_off_axis_deg: 60.0,
        render: RenderOptions::default(),
        from_events: None,
        poses: None,
        close_ups: 0,
    };
    write_board_set(
        &Camera::Scaramuzza(common::headset()),
        &common::board6x8(),
        &opts,
        dir,
        true,
    )
    .unwrap();
}

#[test]
fn corrupt_image_is_named() {
    let t = common::tmp();
    let imgs = t.path().join("imgs");
    render_set(&imgs, 3);
    std::fs::write(imgs.join("frame_0001.png"), b"\x89PNG\r\n\x1a\n garbage").unwrap();
    intrinsics_fails(&imgs, "frame_0001.png");
}

#[test]
fn mixed_image_sizes_are_named() {
    let t = common::tmp();
    let imgs = t.path().join("imgs");
    render_set(&imgs, 3);
    write_png(
        &imgs.join("small.png"),
        &GrayImage {
            width: 320,
            height: 240,
            data: vec![128; 320 * 240],
        },
    )
    .unwrap();
    intrinsics_fails(&imgs, "small.png");
}

#[test]
fn no_board_in_any_image() {
    let t = common::tmp();
    let imgs = t.path().join("imgs");
    std::fs::create_dir_all(&imgs).unwrap();
    for i in 0..3 {
        write_png(
            &imgs.join(format!("blank{i}.png")),
            &GrayImage {
                width: 640,
                height: 480,
                data: vec![100 + i as u8; 640 * 480],
            },
        )
        .unwrap();
    }
    intrinsics_fails(&imgs, "not found in any");
}

#[test]
fn fewer_than_three_views() {
    let t = common::tmp();
    let imgs = t.path().join("imgs");
    render_set(&imgs, 2);
    intrinsics_fails(&imgs, "at least 3 views");
}

#[test]
fn a_single_image_where_a_folder_of_several_is_needed() {
    let t = common::tmp();
    let imgs = t.path().join("imgs");
    render_set(&imgs, 1);
    let one = hmdkit::calib::pipeline::list_images(&imgs)
        .unwrap()
        .remove(0);
    intrinsics_fails(&one, "a single image where a folder of several is needed");
}

#[test]
fn identical_images_are_deduplicated() {
    let t = common::tmp();
    let imgs = t.path().join("imgs");
    render_set(&imgs, 2);
    std::fs::copy(
        imgs.join("frame_0000.png"),
        imgs.join("frame_0000_copy.png"),
    )
    .unwrap();
    intrinsics_fails(&imgs, "at least 3 views");
}

#[test]
fn all_fronto_parallel_views() {
    let t = common::tmp();
    let imgs = t.path().join("imgs");
    std::fs::create_dir_all(&imgs).unwrap();
    let cam = common::headset();
    let target = common::board6x8();
    let rays = RayCache::new(&cam, 2);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    for (k, (x, y, z)) in [
        (-0.9, -0.6, 2.0),
        (0.3, -0.4, 1.6),
        (-0.4, 0.0, 2.4),
        (0.5, 0.2, 1.8),
    ]
    .iter()
    .enumerate()
    {
        let pose = Isometry3::from_parts(
            Translation3::new(*x, *y, *z),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.2 * k as f64),
        );
        let (img, _) = render_board(
            &cam,
            &rays,
            &target,
            &pose,
            &RenderOptions::default(),
            &mut rng,
            String::new(),
        )
        .unwrap();
        write_png(&imgs.join(format!("f{k}.png")), &img).unwrap();
    }
    intrinsics_fails(&imgs, "fronto-parallel");
}

#[test]
fn unreadable_folder_is_named() {
    let t = common::tmp();
    intrinsics_fails(&t.path().join("nope"), "nope");
}

#[test]
fn camera_file_with_non_finite_numbers() {
    let t = common::tmp();
    let bad = t.path().join("cam.yaml");
    let good = t.path().join("good.yaml");
    let (code, _, _) = convert_fixture(&good);
    assert_eq!(code, 0);
    let text = std::fs::read_to_string(&good).unwrap();
    assert!(text.contains("- 161.14670546203945"));
    std::fs::write(&bad, text.replace("- 161.14670546203945", "- .nan")).unwrap();
    convert_fails(&bad, &t.path().join("out.txt"), "non-finite");
}

#[test]
fn truncated_calib_results() {
    let t = common::tmp();
    let txt = t.path().join("calib_results.txt");
    let (code, _, _) = convert_fixture(&txt);
    assert_eq!(code, 0);
    let full = std::fs::read_to_string(&txt).unwrap();
    std::fs::write(&txt, &full[..full.find("#center").unwrap()]).unwrap();
    convert_fails(&txt, &t.path().join("cam.yaml"), "truncated");
}

/// `--version` names the commit, the optional features, the kernels this CPU runs and the
/// OpenCV linked; `-V` stays one line.
#[test]
fn version_names_commit_features_kernels_and_opencv() {
    let dir = common::tmp();
    let long = common::hmdkit_ok_in(dir.path(), &["--version"]);
    assert!(
        long.starts_with(&format!("hmdkit {}", env!("CARGO_PKG_VERSION"))),
        "{long}"
    );
    for key in ["commit:", "features:", "kernels:", "OpenCV:"] {
        assert!(long.contains(key), "no {key} in\n{long}");
    }
    assert!(long.contains("OpenCV:   4."), "{long}");
    let commit = long
        .lines()
        .find_map(|l| l.strip_prefix("commit:"))
        .unwrap()
        .trim()
        .to_string();
    // Built from this checkout: the commit is HEAD's (or says why there is none).
    if let Ok(o) = std::process::Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        && o.status.success()
    {
        assert_eq!(commit, String::from_utf8_lossy(&o.stdout).trim(), "{long}");
    }
    let short = common::hmdkit_ok_in(dir.path(), &["-V"]);
    assert_eq!(
        short.trim(),
        format!("hmdkit {}", env!("CARGO_PKG_VERSION"))
    );
}

#[test]
fn every_subcommand_help_has_an_example_and_every_option_a_description() {
    /// Subcommands listed under "Commands:" in a help text.
    fn commands(help: &str) -> Vec<String> {
        help.lines()
            .skip_while(|l| !l.starts_with("Commands:"))
            .skip(1)
            .take_while(|l| !l.trim().is_empty())
            .filter_map(|l| l.split_whitespace().next().map(str::to_string))
            .filter(|c| c != "help")
            .collect()
    }
    let (_, top, _) = hmdkit(&["--help"]);
    let mut todo: Vec<Vec<String>> = commands(&top).into_iter().map(|c| vec![c]).collect();
    let mut leaves = 0;
    let mut undocumented = Vec::new();
    while let Some(sub) = todo.pop() {
        let mut args: Vec<&str> = sub.iter().map(String::as_str).collect();
        args.push("--help");
        let (code, out, _) = hmdkit(&args);
        assert_eq!(code, 0, "{sub:?}");
        let children = commands(&out);
        if children.is_empty() {
            leaves += 1;
            assert!(
                out.contains("Example"),
                "{sub:?} --help has no example:\n{out}"
            );
            // Every argument and option says what it is: text after its name.
            // (Short help: the text follows on the line; long help: on the next line, indented
            // further.)
            let lines: Vec<&str> = out.lines().collect();
            let mut section = false;
            for (i, l) in lines.iter().enumerate() {
                if l.starts_with("Arguments:") || l.starts_with("Options:") {
                    section = true;
                    continue;
                }
                if !l.trim().is_empty() && !l.starts_with(' ') {
                    section = false;
                }
                let t = l.trim();
                let indent = l.len() - l.trim_start().len();
                if section && indent <= 6 && (t.starts_with('-') || t.starts_with('<')) {
                    let same_line = t.split_once("  ").map_or("", |(_, r)| r.trim());
                    let next_line = lines.get(i + 1).is_some_and(|n| {
                        n.len() - n.trim_start().len() > indent + 2 && !n.trim().starts_with('[')
                    });
                    if (same_line.is_empty() || same_line.starts_with('[')) && !next_line {
                        undocumented.push(format!("{}: {t}", sub.join(" ")));
                    }
                }
            }
        } else {
            todo.extend(
                children
                    .into_iter()
                    .map(|c| [sub.clone(), vec![c]].concat()),
            );
        }
    }
    assert!(leaves >= 23, "only {leaves} subcommands found");
    assert!(
        undocumented.is_empty(),
        "options without help text:\n{}",
        undocumented.join("\n")
    );
}

#[test]
fn project_and_unproject_on_the_command_line() {
    let cam = fixture_camera();
    let (code, out, err) = hmdkit(&[
        "camera",
        "unproject",
        "--camera",
        cam.to_str().unwrap(),
        "600,240",
    ]);
    assert_eq!(code, 0, "{err}");
    let ray: Vec<f64> = out
        .split("-> ")
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .split(',')
        .map(|t| t.parse().unwrap())
        .collect();
    let p = format!("{},{},{}", ray[0], ray[1], ray[2]);
    let (code, out, _) = hmdkit(&["camera", "project", "--camera", cam.to_str().unwrap(), &p]);
    assert_eq!(code, 0);
    let px: Vec<f64> = out
        .split("-> ")
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .split(',')
        .map(|t| t.parse().unwrap())
        .collect();
    assert!(
        (px[0] - 600.0).abs() < 1e-4 && (px[1] - 240.0).abs() < 1e-4,
        "{out}"
    );
    let (code, _, err) = hmdkit(&[
        "camera",
        "project",
        "--camera",
        cam.to_str().unwrap(),
        "1,2",
    ]);
    assert_ne!(code, 0);
    assert!(err.contains("X,Y,Z"), "{err}");
}

/// Six boards (seed 3) rendered through the authors' headset camera into `imgs`.
pub(crate) fn synth_six_boards(imgs: &Path) {
    let cam = fixture_camera();
    let (code, _, err) = hmdkit(&[
        "synth",
        "board",
        "--quiet",
        "--camera",
        cam.to_str().unwrap(),
        "--target",
        &target_path(),
        "--count",
        "6",
        "--seed",
        "3",
        "--out",
        imgs.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn synth_and_intrinsics_are_deterministic() {
    let t = common::tmp();
    let mut outputs = Vec::new();
    for run in 0..2 {
        let imgs = t.path().join(format!("imgs{run}"));
        synth_six_boards(&imgs);
        let out = t.path().join(format!("cam{run}.yaml"));
        let (code, _, err) = intrinsics(&imgs, &out);
        assert_eq!(code, 0, "{err}");
        outputs.push((
            std::fs::read(imgs.join("frame_0003.png")).unwrap(),
            std::fs::read_to_string(&out).unwrap(),
        ));
    }
    assert!(
        outputs[0].0 == outputs[1].0,
        "rendered frames differ between runs"
    );
    // The provenance names the input folder, which differs here; the rest must not.
    let strip = |s: &str| {
        s.lines()
            .filter(|l| !l.contains("source:"))
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(strip(&outputs[0].1), strip(&outputs[1].1));
}

#[test]
fn pose_reports_a_board_that_is_not_found() {
    let t = common::tmp();
    let img = t.path().join("blank.png");
    common::blank_png(&img);
    let cam = fixture_camera();
    let (code, _, err) = hmdkit(&[
        "pose",
        "--camera",
        cam.to_str().unwrap(),
        "--target",
        &target_path(),
        img.to_str().unwrap(),
    ]);
    assert_ne!(code, 0);
    assert!(
        err.contains("blank.png") && err.contains("not found") && err.contains("6x8"),
        "{err}"
    );
}

#[test]
fn pose_of_a_rendered_board() {
    let t = common::tmp();
    let imgs = t.path().join("imgs");
    render_set(&imgs, 1);
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(imgs.join("truth.json")).unwrap()).unwrap();
    let cam = imgs.join("camera.yaml");
    let (code, out, err) = hmdkit(&[
        "pose",
        "--json",
        "--camera",
        cam.to_str().unwrap(),
        "--target",
        &target_path(),
        imgs.join("frame_0000.png").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let est: Vec<f64> = (0..3)
        .map(|r| v["T_camera_from_board"][r][3].as_f64().unwrap())
        .collect();
    let tru: Vec<f64> = (0..3)
        .map(|r| {
            truth["views"][0]["t_camera_from_board"][r][3]
                .as_f64()
                .unwrap()
        })
        .collect();
    // The 7x9 board is symmetric under a half turn: compare the board centre, which is not.
    let centre = |m: &serde_json::Value| -> Vec<f64> {
        (0..3)
            .map(|r| {
                (0..2)
                    .map(|c| m[r][c].as_f64().unwrap() * [0.5 * 7.0 * 0.117, 0.5 * 5.0 * 0.117][c])
                    .sum::<f64>()
                    + m[r][3].as_f64().unwrap()
            })
            .collect()
    };
    let (a, b) = (
        centre(&v["T_camera_from_board"]),
        centre(&truth["views"][0]["t_camera_from_board"]),
    );
    let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    assert!(d < 0.01, "board centre off by {d} m ({est:?} vs {tru:?})");
}

#[test]
fn a_closed_stdout_pipe_ends_quietly() {
    use hmdkit::events::Event;
    use hmdkit::events::aedat4::{Compression, write_aedat4};
    use std::process::Stdio;
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("small.aedat4");
    let events: Vec<Event> = (0..1000)
        .map(|i| Event {
            t_us: 10 * i,
            x: (i % 640) as i16,
            y: (i % 480) as i16,
            on: i % 2 == 0,
        })
        .collect();
    let bytes = write_aedat4(&events, (640, 480), Compression::None, 100).unwrap();
    std::fs::write(&file, bytes).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_hmdkit"))
        .args(["events", "info", file.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Close the reading end before the child writes its report.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
}

/// Predictions on a Unix-microsecond clock against ground truth counted from 0: nothing pairs,
/// and that is an error giving both time ranges, not NaN scores with exit status 0.
/// `--time-offset` (the predictions' clock at the ground truth's 0) pairs them, and the
/// output says how frames were paired.
#[test]
fn eval_without_a_common_clock_fails_and_time_offset_pairs() {
    let t = common::tmp();
    let pose = |k: i64| -> String {
        let j: Vec<String> = (0..16)
            .map(|i| format!("[{}, 0.1, 1.0]", 0.01 * (i + k) as f64))
            .collect();
        format!("[{}]", j.join(", "))
    };
    let lines = |t0: i64| -> String {
        (0..8)
            .map(|k| format!("{{\"t_us\": {}, \"j3d\": {}}}\n", t0 + 33_000 * k, pose(k)))
            .collect()
    };
    std::fs::write(t.path().join("pred.jsonl"), lines(1_605_537_493_718_345)).unwrap();
    std::fs::write(t.path().join("gt.jsonl"), lines(0)).unwrap();
    let e = common::hmdkit_fails_in(
        t.path(),
        &["eval", "--pred", "pred.jsonl", "--gt", "gt.jsonl"],
    );
    assert!(
        e.contains("no ground-truth frame has a prediction within 20 ms"),
        "{e}"
    );
    assert!(
        e.contains("1605537493.718345 s to 1605537493.949345 s"),
        "{e}"
    );
    assert!(e.contains("0.000000 s to 0.231000 s"), "{e}");
    let out = common::hmdkit_ok_in(
        t.path(),
        &[
            "eval",
            "--pred",
            "pred.jsonl",
            "--gt",
            "gt.jsonl",
            "--time-offset",
            "1605537493.718345",
        ],
    );
    assert!(
        out.contains("8 of 8 ground-truth frames have a prediction (paired by time"),
        "{out}"
    );
    assert!(out.contains("| all | 8 | 0.00 | 0.00 |"), "{out}");
}

/// A target that gives the board's square counts (7x9) instead of its inner corners (6x8):
/// the error says what inner_corners counts and which counts find the board.
#[test]
fn square_counts_given_as_inner_corners_get_the_counts_to_use() {
    let t = common::tmp();
    let images = t.path().join("frames");
    render_set(&images, 3);
    let target = t.path().join("squares.yaml");
    std::fs::write(
        &target,
        "name: squares\nkind: checkerboard\ninner_corners: {rows: 7, cols: 9}\nsquare_size_m: 0.117\n",
    )
    .unwrap();
    let out = t.path().join("cam.yaml");
    let (code, _, err) = hmdkit(&[
        "intrinsics",
        "--quiet",
        "--target",
        target.to_str().unwrap(),
        "--images",
        images.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("inner_corners counts the corners where four squares meet"),
        "{err}"
    );
    assert!(
        err.contains("set inner_corners: {rows: 6, cols: 8}"),
        "{err}"
    );
    assert!(!out.exists());
}

/// A square size in millimetres written as metres is accepted with a warning that says so.
#[test]
fn implausible_square_size_is_warned_about() {
    let t = common::tmp();
    let target = t.path().join("mm.yaml");
    std::fs::write(
        &target,
        "name: mm\nkind: checkerboard\ninner_corners: {rows: 6, cols: 8}\nsquare_size_m: 117\n",
    )
    .unwrap();
    let img = t.path().join("blank.png");
    common::blank_png(&img);
    let cam = fixture_camera();
    let (_, _, err) = hmdkit(&[
        "pose",
        "--camera",
        cam.to_str().unwrap(),
        "--target",
        target.to_str().unwrap(),
        img.to_str().unwrap(),
    ]);
    assert!(
        err.contains("warning: ")
            && err.contains("square_size_m is 117 m (millimetres? 117 mm is 0.117 m)"),
        "{err}"
    );
}

/// The calibration's report and `--debug-dir` overlays written into the image folder are
/// skipped by the next run (with a note), which then calibrates from the same views.
#[test]
fn outputs_written_into_the_image_folder_are_not_read_as_views() {
    let t = common::tmp();
    let imgs = t.path().join("imgs");
    render_set(&imgs, 4);
    let args = |o: &str| {
        vec![
            "intrinsics".to_string(),
            "--quiet".into(),
            "--target".into(),
            target_path(),
            "--images".into(),
            imgs.display().to_string(),
            "-o".into(),
            imgs.join(o).display().to_string(),
            "--debug-dir".into(),
            imgs.display().to_string(),
        ]
    };
    let a: Vec<String> = args("cam.yaml");
    let (code, _, err) = hmdkit(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(code, 0, "{err}");
    assert!(imgs.join("cam_report.png").is_file());
    let a: Vec<String> = args("again.yaml");
    let (code, _, err) = hmdkit(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("skipped 5 image(s) hmdkit wrote"), "{err}");
    let views = |f: &str| -> usize {
        let y: serde_yaml_ng::Value =
            serde_yaml_ng::from_str(&std::fs::read_to_string(imgs.join(f)).unwrap()).unwrap();
        y["fit"]["images"].as_sequence().unwrap().len()
    };
    assert_eq!(views("again.yaml"), views("cam.yaml"));
}

/// `error:` is coloured where colour is asked for (a terminal; `CLICOLOR_FORCE=1` stands for
/// one here) and plain where stderr is a pipe, as clap's own messages are.
#[test]
fn errors_are_coloured_on_a_terminal_only() {
    let run = |force: bool| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_hmdkit"));
        c.args(["events", "info", "missing.aedat4"])
            .env_remove("CLICOLOR_FORCE")
            .env_remove("NO_COLOR");
        if force {
            c.env("CLICOLOR_FORCE", "1");
        }
        let out = c.output().unwrap();
        assert_eq!(out.status.code(), Some(1));
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let plain = run(false);
    assert!(plain.starts_with("error: missing.aedat4"), "{plain:?}");
    let coloured = run(true);
    assert!(
        coloured.starts_with("\u{1b}[")
            && coloured.contains("error:")
            && coloured.contains("missing.aedat4"),
        "{coloured:?}"
    );
}

/// `-v` and `-vv` add messages through the logging facade; without them only warnings and
/// errors reach stderr.
#[test]
fn verbosity_flags_add_messages() {
    let t = common::tmp();
    let images = t.path().join("frames");
    render_set(&images, 4);
    let run = |flags: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_hmdkit"))
            .env_remove("HMDKIT_DEBUG")
            .args(flags)
            .args(["--quiet", "intrinsics", "--bootstrap", "0", "--target"])
            .arg(common::root().join("calib_targets/fisheye2-6x8-117mm.yaml"))
            .arg("--images")
            .arg(&images)
            .arg("-o")
            .arg(t.path().join("cam.yaml"))
            .output()
            .unwrap();
        assert!(out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let plain = run(&[]);
    assert!(!plain.contains("debug:"), "{plain}");
    let debug = run(&["-vv"]);
    assert!(debug.contains("debug: largest board tilt"), "{debug}");
    assert!(debug.contains("debug: pass 0 solved"), "{debug}");
}

/// `hmdkit completions SHELL` prints a script that knows the subcommands; `hmdkit man` a roff
/// page, and with `--out` one page per command (not clap's `help` entries).
#[test]
fn completions_and_man_pages() {
    let dir = common::tmp();
    for (shell, marker) in [
        ("bash", "_hmdkit()"),
        ("zsh", "#compdef hmdkit"),
        ("fish", "complete -c hmdkit"),
    ] {
        let out = common::hmdkit_ok_in(dir.path(), &["completions", shell]);
        assert!(out.contains(marker), "{shell}: no {marker}");
        for sub in ["intrinsics", "handeye", "keep-carries"] {
            assert!(out.contains(sub), "{shell}: no {sub}");
        }
    }
    let (code, _, err) = hmdkit(&["completions", "tcsh"]);
    assert_ne!(code, 0);
    assert!(err.contains("invalid value 'tcsh'"), "{err}");
    let page = common::hmdkit_ok_in(dir.path(), &["man"]);
    assert!(
        page.contains(".TH hmdkit 1") && page.contains(".SH NAME"),
        "{page}"
    );
    common::hmdkit_ok_in(dir.path(), &["man", "--out", "man"]);
    let names: Vec<String> = std::fs::read_dir(dir.path().join("man"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    for want in ["hmdkit.1", "hmdkit-intrinsics.1", "hmdkit-gt-run.1"] {
        assert!(names.iter().any(|n| n == want), "no {want} in {names:?}");
    }
    assert!(!names.iter().any(|n| n.contains("-help")), "{names:?}");
    let intr = std::fs::read_to_string(dir.path().join("man/hmdkit-intrinsics.1")).unwrap();
    assert!(intr.contains("keep\\-carries"), "{intr}");
}
