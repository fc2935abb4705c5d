//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use hmdkit::camera::formats::read_camera;
use hmdkit::camera::{Camera, Scaramuzza};
use hmdkit::target::Target;

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The authors' headset camera, read from the bundled fixture.
pub fn headset() -> Scaramuzza {
    match read_camera(
        &root().join("fixtures/cameras/eventego3d-intrinsics.json"),
        None,
    )
    .unwrap()
    .0
    {
        Camera::Scaramuzza(c) => c,
        Camera::Pinhole(_) => unreachable!(),
    }
}

/// The 6x8 / 117 mm board.
pub fn board6x8() -> Target {
    Target::load(&root().join("calib_targets/fisheye2-6x8-117mm.yaml")).unwrap()
}

/// `../shared/data/<name>`, or `None` after a loud notice when it is missing.
pub fn shared_data(name: &str) -> Option<PathBuf> {
    let p = root().join("../shared/data").join(name);
    if p.is_dir() {
        Some(p)
    } else {
        eprintln!(
            "\n*** SKIPPED: {} is missing; this test needs the shared real data ***\n",
            p.display()
        );
        println!("SKIPPED: shared data {} missing", p.display());
        None
    }
}

/// The real images of `../shared/data/fisheye2`: the folder and its image files, or `None`
/// (said loudly) where the shared data is missing.
pub fn fisheye2_images() -> Option<(PathBuf, Vec<PathBuf>)> {
    let dir = shared_data("fisheye2")?;
    let files = hmdkit::calib::pipeline::list_images(&dir).unwrap();
    Some((dir, files))
}

/// The detections of `files`, whole boards or, where none is found, the largest part.
pub fn detect_with_parts(
    files: &[PathBuf],
    target: &Target,
) -> hmdkit::calib::pipeline::Detections {
    let how = hmdkit::calib::pipeline::FolderDetection {
        parts: true,
        trails: false,
    };
    hmdkit::calib::pipeline::detect_folder(files, target, None, how, true).unwrap()
}

/// A fresh temporary folder.
pub fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

/// Whether a folder holds no files.
pub fn is_empty_dir(p: &Path) -> bool {
    std::fs::read_dir(p)
        .map(|mut d| d.next().is_none())
        .unwrap_or(true)
}

/// Run the `hmdkit` binary in `dir`; panics with its output unless it succeeds. Returns stdout.
pub fn hmdkit_ok_in(dir: &Path, args: &[&str]) -> String {
    hmdkit_ok_both(dir, args).0
}

/// Run `hmdkit` in `dir`; panics unless it succeeds. Returns stdout and stderr.
pub fn hmdkit_ok_both(dir: &Path, args: &[&str]) -> (String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hmdkit"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap();
    let (so, se) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(out.status.success(), "hmdkit {args:?} failed:\n{so}\n{se}");
    (so, se)
}

/// Run `hmdkit` in `dir` and expect a clean failure: exit code 1, no panic; returns stderr.
#[allow(dead_code)]
pub fn hmdkit_fails_in(dir: &Path, args: &[&str]) -> String {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hmdkit"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap();
    let se = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "hmdkit {args:?}: {se}");
    assert!(
        !se.contains("panicked") && !se.contains("RUST_BACKTRACE"),
        "{se}"
    );
    se
}

/// A Python interpreter (`python3` on the PATH, else Debian's `/usr/bin/python3`) that can
/// import every module in `modules`; `None` (print a loud SKIPPED line) when there is none.
pub fn python_with(modules: &[&str]) -> Option<String> {
    let script = modules
        .iter()
        .map(|m| format!("import {m}"))
        .collect::<Vec<_>>()
        .join("; ");
    for py in ["python3", "/usr/bin/python3"] {
        let ok = std::process::Command::new(py)
            .args(["-c", &script])
            .output()
            .is_ok_and(|o| o.status.success());
        if ok {
            return Some(py.to_string());
        }
    }
    eprintln!(
        "\n*** SKIPPED: no python3 can import {}; this cross-check needs them ***\n",
        modules.join(", ")
    );
    println!("SKIPPED: python3 without {}", modules.join(", "));
    None
}

/// Write `events` as an AEDAT 4 file of a `size` sensor (LZ4 packets of 64 events).
#[allow(dead_code)]
pub fn write_events(path: &Path, events: &[hmdkit::events::Event], size: (u32, u32)) {
    let bytes = hmdkit::events::aedat4::write_aedat4(
        events,
        size,
        hmdkit::events::aedat4::Compression::Lz4,
        64,
    )
    .unwrap();
    std::fs::write(path, bytes).unwrap();
}

/// A uniform grey 640x480 PNG at `path` (an image with no board).
#[allow(dead_code)]
pub fn blank_png(path: &Path) {
    let img = hmdkit::imageio::GrayImage {
        width: 640,
        height: 480,
        data: vec![90; 640 * 480],
    };
    hmdkit::imageio::write_png(path, &img).unwrap();
}

/// What one recording (a damaged one, in the fuzzing tests) does to the whole pipeline behind
/// `events info`, `run`, `events convert` and `intrinsics --events`: statistics, windows and
/// LNES frames through `model`, both writers, reading into memory and finding moments. Errors
/// are fine; a panic is not. Bounded to 2 M events (a corrupt size may claim billions of rows of
/// fill values).
#[allow(dead_code)]
pub fn whole_event_commands(path: &Path, model: &mut dyn hmdkit::infer::Backend) {
    use hmdkit::events::{Event, EventSource};
    const MAX_EVENTS: u64 = 2_000_000;
    struct Bounded(Box<dyn EventSource>, u64);
    impl EventSource for Bounded {
        fn sensor_size(&self) -> Option<(u32, u32)> {
            self.0.sensor_size()
        }
        fn next_batch(&mut self, out: &mut Vec<Event>) -> anyhow::Result<bool> {
            let n = out.len();
            let more = self.0.next_batch(out)?;
            self.1 += (out.len() - n) as u64;
            Ok(more && self.1 < MAX_EVENTS)
        }
        fn stopped(&self) -> Option<String> {
            self.0.stopped()
        }
    }
    let open = || -> Option<Box<dyn EventSource>> {
        hmdkit::events::open(path)
            .ok()
            .map(|s| Box::new(Bounded(s, 0)) as Box<dyn EventSource>)
    };
    if let Some(s) = open() {
        let _ = hmdkit::events::stats_of_source(s, 100_000);
    }
    if let Some(s) = open() {
        let _ = hmdkit::infer::runner::run_stream(
            s,
            model,
            hmdkit::infer::runner::RunOptions::default(),
            &mut |_, _| Ok(()),
        );
    }
    let dir = path.parent().unwrap();
    for out in ["out.h5", "out.aedat4"] {
        if let Some(s) = open() {
            let frames = [0i64, 1_000_000_000_000_000];
            let _ = hmdkit::events::convert::convert_source(
                s,
                &dir.join(out),
                (640, 480),
                Some(&frames),
            );
        }
    }
    if let Ok(rec) = hmdkit::calib::pipeline::read_recording(path, Some((640, 480)), true) {
        let _ = hmdkit::calib::event_frames::find_moments(
            &rec.events,
            &hmdkit::calib::event_frames::EventFrameOptions::default(),
        );
    }
}

/// Each corner's distance to the nearest true corner (`None`: not in the image), and whether the grid found
/// (`rows x cols`) is wired as the board is: every corner on a different true corner, and
/// neighbours in the grid neighbours on the board (`board_cols` corners per board row).
pub fn errors_to_truth(
    found: &[nalgebra::Point2<f64>],
    (rows, cols): (usize, usize),
    truth: &[Option<[f64; 2]>],
    board_cols: usize,
) -> (Vec<f64>, bool) {
    let mut taken = std::collections::HashSet::new();
    let mut index = Vec::new();
    let errs: Vec<f64> = found
        .iter()
        .map(|p| {
            let (i, e) = truth
                .iter()
                .enumerate()
                .filter_map(|(i, c)| c.map(|c| (i, (c[0] - p.x).hypot(c[1] - p.y))))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            taken.insert(i);
            index.push(((i / board_cols) as i64, (i % board_cols) as i64));
            e
        })
        .collect();
    let adjacent = |a: usize, b: usize| {
        let (p, q) = (index[a], index[b]);
        (p.0 - q.0).abs() + (p.1 - q.1).abs() == 1
    };
    let wired = (0..rows * cols).all(|i| {
        (i % cols + 1 == cols || adjacent(i, i + 1))
            && (i + cols >= rows * cols || adjacent(i, i + cols))
    });
    (errs, taken.len() == found.len() && wired)
}
