//! Bad input across the commands: the table of bad inputs (each fails cleanly, named, with
//! no output), and every option of the common commands given extreme values.

use crate::cli_errors::*;
use crate::common;
use std::path::Path;
use std::process::Command;

/// The fixture model with no recurrence, and a folder's working inputs: `ok.aedat4` (3,000
/// events over a 640x480 sensor) and `good.jsonl` (one pose of 16 joints).
fn tiny_model_and_good_inputs(d: &Path) -> String {
    let ev: Vec<hmdkit::events::Event> = (0..3000)
        .map(|i| hmdkit::events::Event {
            t_us: i * 40,
            x: (i % 640) as i16,
            y: (i % 480) as i16,
            on: i % 3 == 0,
        })
        .collect();
    common::write_events(&d.join("ok.aedat4"), &ev, (640, 480));
    let joints = vec!["[0.0, 0.1, 1.0]"; 16].join(", ");
    std::fs::write(
        d.join("good.jsonl"),
        format!("{{\"t_us\": 0, \"j3d\": [{joints}]}}\n"),
    )
    .unwrap();
    common::root()
        .join("fixtures/model/stateless_tiny.onnx")
        .display()
        .to_string()
}

/// A table of bad inputs across the commands: each fails with exit status 1 (2 where clap
/// rejects an argument's value), a message that
/// names the problem (and the file, where there is one), no panic or backtrace, and leaves
/// no output under the name it was asked for. `cargo test --test it bad_input_table -- --nocapture`
/// prints the table (docs/reliability.md).
#[test]
fn bad_input_table() {
    let t = common::tmp();
    let d = t.path();
    let w = |name: &str, text: &[u8]| std::fs::write(d.join(name), text).unwrap();
    let cam = fixture_camera().display().to_string();
    let target = target_path();
    let model = tiny_model_and_good_inputs(d);
    w("empty.aedat4", b"");
    w("text.h5", b"this is not an HDF5 file");
    w(
        "random.mcap",
        &[
            0x89, 0x4d, 0x43, 0x41, 0x50, 0x30, 0x0d, 0x0a, 1, 2, 3, 4, 5,
        ],
    );
    w(
        "bad.json",
        br#"{"width": 640, "height": 480, "pol": [], "xc": 1, "yc": 1, "c": 1, "d": 0, "e": 0}"#,
    );
    w(
        "extra.yaml",
        b"model: scaramuzza\nimage_size: {width: 640, height: 480}\nwhatever: 1\n",
    );
    w(
        "circles.yaml",
        b"name: c\nkind: circles\ninner_corners: {rows: 4, cols: 5}\nsquare_size_m: 0.03\n",
    );
    w("actions.csv", b"name,start,end\nwalk,0\n");
    w("pred.jsonl", b"{\"t_us\": 0, \"j3d\": 5}\n");
    w("nan.jsonl", b"{\"t_us\": 0, \"j3d\": [[NaN, 0, 0]]}\n");
    w("notes.txt", b"no camera here\n");
    w("model.onnx", b"\x08\x07garbage");
    // A header (or camera file) whose size would allocate terabytes of pixels.
    w(
        "huge.raw",
        b"% format EVT3;height=400000;width=400000\n% end\n\x00\x00\x00\x00",
    );
    let huge_camera = std::fs::read_to_string(fixture_camera())
        .unwrap()
        .replace("\"width\": 640", "\"width\": 4000000");
    w("huge.json", huge_camera.as_bytes());
    w(
        "huge_target.yaml",
        b"name: t\nkind: checkerboard\ninner_corners: {rows: 100000000, cols: 100000000}\nsquare_size_m: 0.03\n",
    );
    std::fs::create_dir_all(d.join("noimages")).unwrap();
    // (arguments, a word of the message, the output that must not appear)
    let cases: Vec<(Vec<String>, &str, Option<&str>)> = [
        (
            vec!["camera", "convert", "missing.yaml", "o1.json"],
            "missing.yaml",
            Some("o1.json"),
        ),
        (
            vec!["camera", "convert", &cam, "o2.xyz"],
            "cannot tell the camera format",
            Some("o2.xyz"),
        ),
        (
            vec!["camera", "convert", "bad.json", "o3.yaml"],
            "pol",
            Some("o3.yaml"),
        ),
        (
            vec!["camera", "convert", "extra.yaml", "o4.json"],
            "extra.yaml",
            Some("o4.json"),
        ),
        (
            vec!["camera", "convert", "notes.txt", "o5.yaml"],
            "notes.txt",
            Some("o5.yaml"),
        ),
        (
            vec!["camera", "project", "--camera", &cam, "1,2"],
            "1,2",
            None,
        ),
        (
            vec!["camera", "project", "--camera", "missing.json", "0,0,1"],
            "missing.json",
            None,
        ),
        (
            vec!["events", "info", "missing.aedat4"],
            "missing.aedat4",
            None,
        ),
        (
            vec!["events", "info", "notes.txt"],
            "unknown event file type",
            None,
        ),
        (vec!["events", "info", "empty.aedat4"], "empty.aedat4", None),
        (vec!["events", "info", "text.h5"], "text.h5", None),
        (
            vec!["events", "convert", "ok.aedat4", "o6.txt"],
            ".aedat4 or .h5",
            Some("o6.txt"),
        ),
        (
            vec!["events", "convert", "missing.aedat4", "o7.h5"],
            "missing.aedat4",
            Some("o7.h5"),
        ),
        (
            vec![
                "events",
                "convert",
                "ok.aedat4",
                "o8.h5",
                "--sensor",
                "640by480",
            ],
            "WxH",
            Some("o8.h5"),
        ),
        (
            vec![
                "run",
                "--model",
                "missing.onnx",
                "--events",
                "ok.aedat4",
                "--out",
                "o9.jsonl",
            ],
            "missing.onnx",
            Some("o9.jsonl"),
        ),
        (
            vec![
                "run",
                "--model",
                "model.onnx",
                "--events",
                "ok.aedat4",
                "--out",
                "o10.jsonl",
            ],
            "not an ONNX model",
            Some("o10.jsonl"),
        ),
        (
            vec![
                "run",
                "--model",
                &model,
                "--events",
                "ok.aedat4",
                "--out",
                "o11.jsonl",
                "--stride-events",
                "0",
            ],
            "--stride-events",
            Some("o11.jsonl"),
        ),
        (
            vec![
                "run",
                "--model",
                &model,
                "--events",
                "ok.aedat4",
                "--out",
                "o12.jsonl",
                "--window-ms",
                "0",
            ],
            "--window-ms",
            Some("o12.jsonl"),
        ),
        (
            vec![
                "run",
                "--model",
                &model,
                "--events",
                "ok.aedat4",
                "--out",
                "o13.jsonl",
                "--threads",
                "0",
            ],
            "--threads",
            Some("o13.jsonl"),
        ),
        (
            vec![
                "run",
                "--model",
                &model,
                "--events",
                "ok.aedat4",
                "--out",
                "o14.jsonl",
                "--reconnect-s=-1",
            ],
            "--reconnect-s",
            Some("o14.jsonl"),
        ),
        (
            vec![
                "run",
                "--model",
                &model,
                "--events",
                "empty.aedat4",
                "--out",
                "o15.jsonl",
            ],
            "empty.aedat4",
            Some("o15.jsonl"),
        ),
        (
            vec![
                "run",
                "--model",
                &model,
                "--events",
                "ok.aedat4",
                "--out",
                "o16.jsonl",
                "--mode",
                "fast",
            ],
            "latency or throughput",
            Some("o16.jsonl"),
        ),
        (
            vec![
                "run",
                "--model",
                &model,
                "--events",
                "ok.aedat4",
                "--out",
                "o17.jsonl",
                "--j3d-frame",
                "opengl",
            ],
            "camera",
            Some("o17.jsonl"),
        ),
        (
            vec!["eval", "--pred", "missing.jsonl", "--gt", "good.jsonl"],
            "missing.jsonl",
            None,
        ),
        (
            vec!["eval", "--pred", "pred.jsonl", "--gt", "pred.jsonl"],
            "j3d",
            None,
        ),
        (
            vec!["eval", "--pred", "nan.jsonl", "--gt", "nan.jsonl"],
            "nan.jsonl",
            None,
        ),
        (
            vec![
                "eval",
                "--pred",
                "pred.jsonl",
                "--gt",
                "pred.jsonl",
                "--max-dt-ms=-1",
            ],
            "--max-dt-ms",
            None,
        ),
        (
            vec![
                "eval",
                "--pred",
                "pred.jsonl",
                "--gt",
                "pred.jsonl",
                "--time-offset",
                "nan",
            ],
            "--time-offset",
            None,
        ),
        (
            vec!["pose", "--camera", &cam, "--target", &target, "missing.png"],
            "missing.png",
            None,
        ),
        (
            vec![
                "pose",
                "--camera",
                &cam,
                "--target",
                "circles.yaml",
                "missing.png",
            ],
            "circles",
            None,
        ),
        (
            vec![
                "intrinsics",
                "--target",
                &target,
                "--images",
                "noimages",
                "-o",
                "o18.yaml",
            ],
            "no images",
            Some("o18.yaml"),
        ),
        (
            vec![
                "intrinsics",
                "--target",
                "missing.yaml",
                "--images",
                "noimages",
                "-o",
                "o19.yaml",
            ],
            "missing.yaml",
            Some("o19.yaml"),
        ),
        (
            vec!["gt", "merge", "--out", "o20", "missing_shard"],
            "missing_shard",
            Some("o20/sequence.json"),
        ),
        (
            vec!["gt", "mcap", "--gt", "missing_gt", "-o", "o21.mcap"],
            "missing_gt",
            Some("o21.mcap"),
        ),
        (
            vec![
                "track",
                "--rig",
                "missing_rig",
                "--target",
                &target,
                "--hmd",
                "missing.yaml",
                "-o",
                "o22.csv",
            ],
            "missing_rig",
            Some("o22.csv"),
        ),
        (
            vec!["demo", "--root", "noimages", "--out", "o23"],
            "--root",
            Some("o23"),
        ),
        (
            vec![
                "camera",
                "undistort",
                "--camera",
                &cam,
                "missing.png",
                "-o",
                "o24.png",
            ],
            "missing.png",
            Some("o24.png"),
        ),
        (
            vec![
                "gt",
                "ee3d",
                "--gt",
                "missing_gt",
                "--trajectory",
                "t.csv",
                "--out",
                "o25",
                "--name",
                "s",
            ],
            "missing_gt",
            Some("o25/s"),
        ),
        (
            vec![
                "synth",
                "board",
                "--camera",
                "missing.json",
                "--target",
                &target,
                "--out",
                "o26",
            ],
            "missing.json",
            Some("o26/truth.json"),
        ),
        (
            vec![
                "handeye",
                "--event-camera",
                "missing.json",
                "--event-images",
                "noimages",
                "--rgb-camera",
                "missing_rgb.yaml",
                "--rgb-images",
                "noimages",
                "--floor-target",
                &target,
                "--head-target",
                &target,
                "-o",
                "o27.yaml",
            ],
            "missing.json",
            Some("o27.yaml"),
        ),
        (
            vec![
                "events",
                "convert",
                "ok.aedat4",
                "o28.h5",
                "--gt",
                "missing.json",
            ],
            "missing.json",
            Some("o28.h5"),
        ),
        (
            vec!["events", "convert", "huge.raw", "o29.h5"],
            "declares a 400000x400000 sensor",
            Some("o29.h5"),
        ),
        (
            vec![
                "intrinsics",
                "--events",
                "huge.raw",
                "--target",
                &target,
                "-o",
                "o30.yaml",
            ],
            "declares a 400000x400000 sensor",
            Some("o30.yaml"),
        ),
        (
            vec![
                "run",
                "--model",
                &model,
                "--events",
                "ok.aedat4",
                "--out",
                "o31.jsonl",
                "--sensor",
                "100000x100000",
            ],
            "each side must be from 1 to 16384",
            Some("o31.jsonl"),
        ),
        (
            vec!["camera", "convert", "huge.json", "o32.yaml"],
            "4000000x480",
            Some("o32.yaml"),
        ),
        (
            vec![
                "synth",
                "board",
                "--camera",
                &cam,
                "--target",
                "huge_target.yaml",
                "--out",
                "o33",
            ],
            "at most 1000 a side",
            Some("o33"),
        ),
    ]
    .into_iter()
    .map(|(a, m, o)| (a.into_iter().map(str::to_string).collect(), m, o))
    .collect();
    let mut rows = vec!["| command | message (first line) |\n|---|---|".to_string()];
    for (args, needle, output) in &cases {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = Command::new(env!("CARGO_BIN_EXE_hmdkit"))
            .args(&a)
            .current_dir(d)
            .env("RUST_BACKTRACE", "1")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        let first = err
            .lines()
            .find(|l| l.starts_with("error"))
            .unwrap_or("")
            .to_string();
        // 1 for hmdkit's errors, 2 for an argument clap cannot parse.
        assert!(matches!(out.status.code(), Some(1 | 2)), "{a:?}: {err}");
        assert!(
            !err.contains("panicked") && !err.contains("backtrace"),
            "{a:?}: {err}"
        );
        // Piped stderr: plain text, no colour codes.
        assert!(!err.contains('\u{1b}'), "{a:?}: colour codes in {err:?}");
        assert!(err.contains(needle), "{a:?}: expected {needle:?} in {err}");
        if let Some(o) = output {
            assert!(!d.join(o).exists(), "{a:?}: {o} was written");
        }
        rows.push(format!(
            "| `hmdkit {}` | {} |",
            a.join(" "),
            first.replace('|', "\\|")
        ));
    }
    println!("{}", rows.join("\n"));
    assert!(cases.len() >= 40, "{} cases", cases.len());
}

/// Every option of the common commands, given an extreme value (zero, negative, NaN, huge,
/// past 32 and 64 bits): each run ends within its time limit with exit status 0, 1 or 2 and
/// no panic. The options are read from each command's `--help`, so a new option is covered
/// without editing this test.
#[test]
fn extreme_option_values_never_panic_or_hang() {
    let t = common::tmp();
    let d = t.path();
    let cam = fixture_camera().display().to_string();
    let target = target_path();
    let model = tiny_model_and_good_inputs(d);
    let view = "view/frame_0000.png";
    for args in [
        vec![
            "synth", "board", "--camera", &cam, "--target", &target, "--count", "1", "--out",
            "view", "--quiet",
        ],
        vec![
            "synth",
            "studio",
            "--camera",
            &cam,
            "--out",
            "st",
            "--frames",
            "2",
            "--cameras",
            "2",
        ],
        vec!["synth", "sequence", "--out", "seq", "--frames", "2"],
    ] {
        common::hmdkit_ok_in(d, &args);
    }
    // (subcommand words, the rest of a run that works)
    let bases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (
            vec!["run"],
            vec![
                "--model",
                &model,
                "--events",
                "ok.aedat4",
                "--out",
                "o.jsonl",
            ],
        ),
        (vec!["events", "info"], vec!["ok.aedat4"]),
        (vec!["events", "convert"], vec!["ok.aedat4", "o.h5"]),
        (
            vec!["intrinsics"],
            vec!["--events", "ok.aedat4", "--target", &target, "-o", "c.yaml"],
        ),
        (
            vec!["eval"],
            vec!["--pred", "good.jsonl", "--gt", "good.jsonl"],
        ),
        (
            vec!["pose"],
            vec!["--camera", &cam, "--target", &target, view],
        ),
        (vec!["camera", "project"], vec!["--camera", &cam, "0,0,1"]),
        (
            vec!["camera", "unproject"],
            vec!["--camera", &cam, "320,240"],
        ),
        (
            vec!["camera", "undistort"],
            vec!["--camera", &cam, view, "-o", "u.png"],
        ),
        (
            vec!["handeye"],
            vec![
                "--event-camera",
                "st/handeye/event.yaml",
                "--event-images",
                "st/handeye/ev",
                "--rgb-camera",
                "st/handeye/rgb.yaml",
                "--rgb-images",
                "st/handeye/rgb",
                "--floor-target",
                "st/handeye/floor.yaml",
                "--head-target",
                "st/handeye/head.yaml",
                "-o",
                "hmd.yaml",
            ],
        ),
        (
            vec!["track"],
            vec![
                "--rig",
                "st/capture",
                "--target",
                "st/handeye/head.yaml",
                "--hmd",
                "st/handeye/truth.yaml",
                "-o",
                "traj.csv",
            ],
        ),
        (
            vec!["gt", "run"],
            vec![
                "--trajectory",
                "seq/trajectory.csv",
                "--camera",
                &cam,
                "--smpl-model",
                "seq/model.npz",
                "--smpl",
                "seq/smpl",
                "--out",
                "g",
            ],
        ),
        (
            vec!["synth", "board"],
            vec![
                "--camera", &cam, "--target", &target, "--count", "2", "--out", "sb",
            ],
        ),
        (
            vec!["synth", "sequence"],
            vec!["--out", "sq", "--frames", "2"],
        ),
        (
            vec!["synth", "egocentric"],
            vec![
                "--camera",
                &cam,
                "--out",
                "ego",
                "--name",
                "e",
                "--seconds",
                "0.04",
                "--supersample",
                "1",
            ],
        ),
        (
            vec!["synth", "studio"],
            vec![
                "--camera",
                &cam,
                "--out",
                "st2",
                "--frames",
                "1",
                "--cameras",
                "1",
            ],
        ),
    ];
    let values = [
        "0",
        "-1",
        "nan",
        "1e300",
        "4000000000",
        "18446744073709551617",
    ];
    let limit = std::time::Duration::from_secs(60);
    let mut runs: Vec<Vec<String>> = Vec::new();
    for (command, rest) in &bases {
        // The base run itself works (the recording has no board for intrinsics to find), so
        // that each option below is tried on a command that gets to use it.
        let out = Command::new(env!("CARGO_BIN_EXE_hmdkit"))
            .args(command)
            .arg("--quiet")
            .args(rest)
            .current_dir(d)
            .output()
            .unwrap();
        let expected = if command[0] == "intrinsics" { 1 } else { 0 };
        assert_eq!(
            out.status.code(),
            Some(expected),
            "{command:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let (_, help, _) = hmdkit(&[&command[..], &["--help"]].concat());
        let options: Vec<String> = help
            .lines()
            .filter_map(|l| {
                let l = l.trim_start();
                let l = l.strip_prefix("-o, ").unwrap_or(l);
                let (name, rest) = l.split_once(' ')?;
                (name.starts_with("--") && rest.starts_with('<')).then(|| name.to_string())
            })
            .collect();
        assert!(!options.is_empty(), "{command:?}: no options in its help");
        for opt in &options {
            for v in values {
                // Options before the positional arguments, which may take several values.
                let quiet = "--quiet".to_string();
                let args: Vec<String> = command
                    .iter()
                    .map(|s| s.to_string())
                    .chain([quiet, format!("{opt}={v}")])
                    .chain(rest.iter().map(|s| s.to_string()))
                    .collect();
                runs.push(args);
            }
        }
    }
    let one = |args: &Vec<String>| {
        let mut child = Command::new(env!("CARGO_BIN_EXE_hmdkit"))
            .args(args)
            .current_dir(d)
            .env("RUST_BACKTRACE", "1")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let start = std::time::Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if start.elapsed() > limit {
                child.kill().unwrap();
                return Some(format!("{args:?}: still running after {limit:?}"));
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        };
        let mut err = String::new();
        std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
        (!matches!(status.code(), Some(0..=2)) || err.contains("panicked"))
            .then(|| format!("{args:?}: {status} {err}"))
    };
    // Two at a time; each worker takes every other run.
    let (runs, one) = (&runs, &one);
    let failures: Vec<String> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..2)
            .map(|k| {
                s.spawn(move || {
                    runs.iter()
                        .skip(k)
                        .step_by(2)
                        .filter_map(one)
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|w| w.join().unwrap())
            .collect()
    });
    println!("{} runs with extreme option values", runs.len());
    assert!(
        failures.is_empty(),
        "{} failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
