//! `hmdkit bench`: speed as medians, against a baseline run in the same command. The
//! dispatch and `bench intrinsics` on rendered images here; each other benchmark in a file of
//! its own.

/// `println!` for the benchmarks' results: printed, or kept for `--json` ([`Capture`]).
macro_rules! say {
    () => {
        $crate::cli::bench::emit(String::new())
    };
    ($($t:tt)*) => {
        $crate::cli::bench::emit(format!($($t)*))
    };
}

use anyhow::{Result, bail};
use nalgebra::Point2;
use rayon::prelude::*;

use crate::calib::IntrinsicsOptions;
use crate::calib::pipeline::{calibrate_folder, list_images};
use crate::camera::Camera;
use crate::camera::formats::read_camera;
use crate::imageio::read_gray;
use crate::synth::events::SlideOptions;
use crate::synth::{BoardSetOptions, RenderOptions, write_board_set};
use crate::target::Target;
use crate::target::detect::{Detection, canonical_order, detect_board, detect_board_sb_accuracy};

/// `hmdkit bench`: one benchmark, its results as text (markdown tables) or JSON.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
    /// Print the results as one JSON object instead of text: the CPU, every table as rows of
    /// named columns (numbers as numbers), and every other line as a note.
    #[arg(long, global = true)]
    json: bool,
}

/// The benchmarks.
#[derive(clap::Subcommand)]
pub enum Command {
    /// Time `intrinsics` end to end on synthetic frames, against a baseline detector.
    #[command(
        after_help = "Example:\n  hmdkit bench intrinsics --frames 40 --repeats 5\n  hmdkit bench intrinsics --raw-session --frames 16 --repeats 3\n\n\
Renders the frames once (not timed), then calibrates them REPEATS times and prints medians: \
read, detect, calibrate, total wall; and detection against the baseline (OpenCV's SB in its own \
accuracy mode), in the same process, as a ratio, with each detector's corner error vs the truth."
    )]
    Intrinsics {
        /// Synthetic frames calibrated per repeat.
        #[arg(long, default_value_t = 40)]
        frames: usize,
        /// Repeats; medians are printed.
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Frames reconstructed from event slides instead of plain renders.
        #[arg(long)]
        events: bool,
        /// Calibrate straight from a simulated raw event session of FRAMES slides
        /// (`intrinsics --events`), against decoding the recording alone.
        #[arg(long, conflicts_with = "events")]
        raw_session: bool,
        /// Folder holding `fixtures/` and `calib_targets/`.
        #[arg(long)]
        root: Option<std::path::PathBuf>,
    },
    /// Time multi-view head-board tracking from detected corners (6 cameras).
    #[command(
        after_help = "Example:\n  hmdkit bench track --frames 300 --repeats 3\n\n\
Synthetic corners (0.3 px noise) of the studio's head board in 6 cameras; prints the median \
frames per second of the multi-view solve (parallel over frames), against the same \
multi-view solve on the shared least-squares core (the previous version) in the \
same process as the baseline, and single-view PnP for scale."
    )]
    Track {
        /// Frames tracked per repeat.
        #[arg(long, default_value_t = 300)]
        frames: usize,
        /// Repeats; medians are printed.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
    },
    /// Time `track` end to end from images: reading, detection, solve (6 cameras, 1920x1080).
    #[command(
        after_help = "Example:\n  hmdkit bench capture --frames 30 --repeats 3\n\n\
Renders a capture of the studio's head board moving in front of 6 RGB cameras (once, not \
timed), then detects and tracks it REPEATS times and prints median frames per second end to \
end: hmdkit's search (each frame first near the camera's previous board, quick mode after a \
miss) against the same pipeline searching every frame whole (the baseline), in the same process."
    )]
    Capture {
        /// Frames of the rendered capture.
        #[arg(long, default_value_t = 30)]
        frames: usize,
        /// Repeats; medians are printed.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
    },
    /// Time event decoding and LNES on one core.
    #[command(
        after_help = "Example:\n  hmdkit bench events --events 5000000 --repeats 5\n\n\
A synthetic 640x480 stream (about 3 M events/s), written as LZ4 AEDAT 4 in memory (not timed), \
then on one thread: decoding, LNES frames of every 33 ms window, and both; printed as median \
million events per second, against LZ4 decompression of the same packets alone by lz4_flex's \
frame decoder (the baseline), in the same process; hmdkit's own LZ4 frame reader alone is a row \
too (the least the decoder must do)."
    )]
    Events {
        /// Events of the synthetic recording.
        #[arg(long, default_value_t = 5_000_000)]
        events: usize,
        /// Repeats; medians are printed.
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Also time decode + LNES on this AEDAT 4 recording, held in memory and read until
        /// --events events have passed, e.g. ../shared/data/events/dvxplorer_sample.aedat4.
        #[arg(long)]
        recording: Option<std::path::PathBuf>,
    },
    /// Time `run`: the model per step (tract) against onnxruntime, and end to end.
    #[command(
        after_help = "Example:\n  hmdkit bench run --steps 100 --threads 1\n\n\
The model (default: the fixture export of EventEgo3D++) runs the recurrence on seeded sparse \
LNES frames: median milliseconds per step for tract without hmdkit's kernels (the previous \
version), with them on 1 and --threads threads, and two one-thread models stepping at once, one per core \
(the ceiling of any two-thread split with the same kernels), then end to \
end (a synthetic AEDAT 4 recording: decoding, windows, LNES, model, JSON lines) as poses per \
second. The baseline is onnxruntime on the same model (tools/ort_bench.py, through python3 in \
the same command; skipped with a notice when onnxruntime is not importable), printed as a ratio. \
A roofline follows: the model's multiply-adds per step (convolutions and matrix products, \
counted on tract's graph) against this CPU's fused multiply-add peak, measured on 1 and 2 \
threads, as the fastest rate any engine computing the graph directly could reach. \
--profile prints tract's time per operator instead (-vv: every node, on stderr). \
On a CPU with AVX-512, HMDKIT_AVX512=0 keeps hmdkit's AVX2 kernels, to compare the two."
    )]
    Run {
        /// Model steps timed per engine (after 3 warm-up steps).
        #[arg(long, default_value_t = 100)]
        steps: usize,
        /// Threads for tract's multithreaded matrix products (and onnxruntime's second run).
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// ONNX model (hmdkit's contract).
        #[arg(long)]
        model: Option<std::path::PathBuf>,
        /// Folder holding `fixtures/` and `tools/`.
        #[arg(long)]
        root: Option<std::path::PathBuf>,
        /// Print tract's time per operator type (one thread) and the slowest nodes, then stop.
        #[arg(long)]
        profile: bool,
        /// Seconds of real-time replay, and of live loopback TCP input, for the latency table (0:
        /// none).
        #[arg(long, default_value_t = 10.0)]
        realtime_s: f64,
        /// Only the latency table.
        #[arg(long)]
        latency_only: bool,
    },
    /// Time ground truth per frame: transform, 2D joints, 16-ray visibility, 640x480 masks.
    #[command(
        after_help = "Example:\n  hmdkit bench gt --frames 400 --repeats 3\n\n\
Posed procedural bodies of SMPL's size, one closed surface of 6890 vertices and 13776 faces \
(synth::body::smpl_sized_body; or your SMPL model with --smpl-model), posed once, not timed, through \
the authors' headset model, in parallel over frames. Prints median frames per second of \
transform + 2D + visibility (the mesh's BVH refitted per frame) against rebuilding the mesh \
every frame, and of the same with masks by rasterisation against masks by per-pixel ray \
casting (the reference), in the same process."
    )]
    Gt {
        /// Frames of ground truth per repeat.
        #[arg(long, default_value_t = 400)]
        frames: usize,
        /// Repeats; medians are printed.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Folder holding `fixtures/`.
        #[arg(long)]
        root: Option<std::path::PathBuf>,
        /// Your SMPL model (.npz) instead of the procedural body: SMPL's own 6890 vertices
        /// and 13776 faces.
        #[arg(long)]
        smpl_model: Option<std::path::PathBuf>,
    },
    /// Time the egocentric simulator (`synth egocentric`) end to end and per image.
    #[command(
        after_help = "Example:\n  hmdkit bench synth --seconds 1 --repeats 3\n\n\
Generates SECONDS of the procedural body (walk, wave, squat, kick) through the authors' headset \
model REPEATS times, at supersample 2 (the default) and 1, and prints the median seconds of \
data per wall second and events per pose; then the median time of one rendered image \
(rasterised body and analytic ground, shaded) against a per-pixel ray cast of the same mesh \
(the ground truth's reference mask), in the same process."
    )]
    Synth {
        /// Seconds of data per repeat.
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
        /// Repeats; medians are printed.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Folder holding `fixtures/`.
        #[arg(long)]
        root: Option<std::path::PathBuf>,
    },
}

use crate::util::median;

/// Where [`say!`] writes: `None` prints, `Some` keeps the lines for `--json`.
static CAPTURE: std::sync::Mutex<Option<String>> = std::sync::Mutex::new(None);

/// One line of a benchmark's results (see [`say!`]).
pub(crate) fn emit(line: String) {
    let mut capture = CAPTURE.lock().unwrap_or_else(|e| e.into_inner());
    match capture.as_mut() {
        Some(kept) => {
            kept.push_str(&line);
            kept.push('\n');
        }
        None => println!("{line}"),
    }
}

/// The CPU the figures come from, as every benchmark names it: model, family and model
/// numbers (which tell Zen generations apart), logical CPUs and the kernel path.
pub fn cpu_description() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |key: &str| {
        info.lines()
            .find(|l| l.split(':').next().map(str::trim) == Some(key))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
    };
    let name = field("model name").unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let family = match (field("cpu family"), field("model")) {
        (Some(f), Some(m)) => format!(" (family {f}, model {m})"),
        _ => String::new(),
    };
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    format!(
        "{name}{family}, {threads} logical CPUs, kernels: {}",
        hmdkit_kernels::kernel_path()
    )
}

/// The markdown `text` a benchmark printed as JSON: tables (a `|` header row, a `|---`
/// separator, `|` rows) become `{title, columns, rows}` with the line before each as its
/// title; numbers are numbers, other cells strings; every other line is a note.
pub fn results_json(benchmark: &str, text: &str) -> serde_json::Value {
    let cells = |l: &str| -> Vec<String> {
        l.trim()
            .trim_matches('|')
            .split('|')
            .map(|c| c.trim().to_string())
            .collect()
    };
    let value = |c: &str| match c.parse::<f64>() {
        Ok(x) if x.is_finite() => serde_json::json!(x),
        _ => serde_json::json!(c),
    };
    let lines: Vec<&str> = text.lines().collect();
    let (mut notes, mut tables) = (Vec::new(), Vec::new());
    let mut i = 0;
    while i < lines.len() {
        let l = lines[i].trim();
        let is_table = l.starts_with('|')
            && lines
                .get(i + 1)
                .is_some_and(|n| n.trim().starts_with("|---"));
        if !is_table {
            if !l.is_empty() {
                notes.push(l.to_string());
            }
            i += 1;
            continue;
        }
        // The line before the table titles it (it was a note until now).
        let title = match lines[..i].iter().rev().find(|p| !p.trim().is_empty()) {
            Some(p)
                if !p.trim().starts_with('|')
                    && notes.last().map(String::as_str) == Some(p.trim()) =>
            {
                notes.pop()
            }
            _ => None,
        };
        let columns = cells(l);
        let mut rows = Vec::new();
        i += 2;
        while i < lines.len() && lines[i].trim().starts_with('|') {
            let row: serde_json::Map<String, serde_json::Value> = columns
                .iter()
                .cloned()
                .zip(cells(lines[i]).iter().map(|c| value(c)))
                .collect();
            rows.push(serde_json::Value::Object(row));
            i += 1;
        }
        tables.push(serde_json::json!({"title": title, "columns": columns, "rows": rows}));
    }
    serde_json::json!({
        "benchmark": benchmark,
        "cpu": cpu_description(),
        "tables": tables,
        "notes": notes,
    })
}

/// Run a benchmark; with `--json`, its results as one JSON object.
pub fn run(a: Args, quiet: bool) -> Result<()> {
    let name = match &a.command {
        Command::Intrinsics { .. } => "intrinsics",
        Command::Track { .. } => "track",
        Command::Capture { .. } => "capture",
        Command::Gt { .. } => "gt",
        Command::Synth { .. } => "synth",
        Command::Events { .. } => "events",
        Command::Run { .. } => "run",
    };
    if !a.json {
        say!("CPU: {}", cpu_description());
        return run_command(a.command, quiet);
    }
    *CAPTURE.lock().unwrap_or_else(|e| e.into_inner()) = Some(String::new());
    let result = run_command(a.command, true);
    let text = CAPTURE
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .take()
        .unwrap_or_default();
    result?;
    println!(
        "{}",
        serde_json::to_string_pretty(&results_json(name, &text))?
    );
    Ok(())
}

fn run_command(c: Command, quiet: bool) -> Result<()> {
    let (frames, repeats, events, root) = match c {
        Command::Intrinsics {
            frames,
            repeats,
            raw_session: true,
            root,
            ..
        } => return bench_raw_session(frames, repeats, &super::fixtures_root(root)?, quiet),
        Command::Intrinsics {
            frames,
            repeats,
            events,
            root,
            ..
        } => (frames, repeats, events, super::fixtures_root(root)?),
        Command::Track { frames, repeats } => return bench_track(frames, repeats),
        Command::Capture { frames, repeats } => return bench_capture(frames, repeats, quiet),
        Command::Gt {
            frames,
            repeats,
            root,
            smpl_model,
        } => {
            return bench_gt(
                frames,
                repeats,
                &super::fixtures_root(root)?,
                smpl_model.as_deref(),
            );
        }
        Command::Synth {
            seconds,
            repeats,
            root,
        } => return bench_synth(seconds, repeats, &super::fixtures_root(root)?),
        Command::Events {
            events,
            repeats,
            recording,
        } => return bench_events(events, repeats, recording.as_deref()),
        Command::Run {
            steps,
            threads,
            model,
            root,
            profile,
            realtime_s,
            latency_only,
        } => {
            let root = super::fixtures_root(root)?;
            let model = model.unwrap_or_else(|| root.join("fixtures/model/eventego3d_random.onnx"));
            if !latency_only {
                bench_run(steps, threads, &model, &root, profile)?;
            }
            if realtime_s > 0.0 && !profile {
                bench_latency(&model, threads, realtime_s)?;
            }
            return Ok(());
        }
    };
    if repeats == 0 || frames < 3 {
        bail!("--repeats must be at least 1 and --frames at least 3");
    }
    let (camera, target) = headset_and_board(&root)?;
    let dir = tempfile::tempdir()?;
    let opts = BoardSetOptions {
        count: frames,
        seed: 7,
        max_off_axis_deg: 78.0,
        render: RenderOptions::default(),
        from_events: events.then(SlideOptions::default),
        poses: None,
        close_ups: 0,
    };
    let truth = write_board_set(&camera, &target, &opts, dir.path(), quiet)?;
    let Camera::Scaramuzza(_) = camera else {
        bail!("bench camera must be Scaramuzza")
    };
    let (mut read, mut det, mut cal, mut wall) = (vec![], vec![], vec![], vec![]);
    for _ in 0..repeats {
        let t = std::time::Instant::now();
        // Without the bootstrap, so that the figures compare with earlier ones.
        let (d, _) = calibrate_folder(
            dir.path(),
            &target,
            &IntrinsicsOptions {
                bootstrap_resamples: 0,
                ..IntrinsicsOptions::default()
            },
            None,
            true,
        )?;
        wall.push(t.elapsed().as_secs_f64());
        read.push(d.timings.read_s);
        det.push(d.timings.detect_s);
        cal.push(d.timings.calibrate_s);
    }
    // Detection alone, ours against the baseline, on the same decoded frames.
    let files = list_images(dir.path())?;
    let images: Vec<_> = files
        .iter()
        .map(|p| read_gray(p))
        .collect::<Result<_, _>>()?;
    type Detect = fn(&crate::imageio::GrayImage, &Target) -> Result<Option<Detection>>;
    let mut rows = Vec::new();
    for (name, f) in [
        (
            "hmdkit (SB quick + scaled cornerSubPix)",
            detect_board as Detect,
        ),
        (
            "baseline (SB accuracy mode)",
            detect_board_sb_accuracy as Detect,
        ),
    ] {
        let mut times = Vec::new();
        let mut found = 0;
        let mut errs = Vec::new();
        for _ in 0..repeats {
            let t = std::time::Instant::now();
            let res: Vec<Option<Detection>> = images
                .par_iter()
                .map(|im| f(im, &target))
                .collect::<Result<_>>()?;
            times.push(t.elapsed().as_secs_f64());
            found = res.iter().filter(|d| d.is_some()).count();
            errs.clear();
            for (d, v) in res.iter().zip(&truth.views) {
                let (Some(d), false) = (d, events) else {
                    continue;
                };
                let tp: Vec<Point2<f64>> = v
                    .corners_px
                    .iter()
                    .map(|p| {
                        p.map(|q| Point2::new(q[0], q[1]))
                            .unwrap_or(Point2::origin())
                    })
                    .collect();
                let canon =
                    canonical_order(&tp, target.inner_corners.rows, target.inner_corners.cols);
                errs.extend(d.corners.iter().zip(&canon).map(|(a, b)| (a - b).norm()));
            }
        }
        let err = if errs.is_empty() {
            f64::NAN
        } else {
            errs.iter().sum::<f64>() / errs.len() as f64
        };
        rows.push((name, median(&times), found, err));
    }
    say!(
        "intrinsics, {frames} {} 640x480 frames, {repeats} repeats, medians, {} threads",
        if events { "event-slide" } else { "plain" },
        rayon::current_num_threads()
    );
    say!("| stage | seconds |\n|---|---|");
    say!(
        "| read | {:.3} |\n| detect | {:.3} |\n| calibrate | {:.3} |\n| total wall | {:.3} |",
        median(&read),
        median(&det),
        median(&cal),
        median(&wall)
    );
    say!();
    say!(
        "| detector | detect s | ratio to baseline | boards found | mean corner error vs truth, px |\n|---|---|---|---|---|"
    );
    let base = rows[1].1;
    for (name, t, found, err) in &rows {
        say!(
            "| {name} | {t:.3} | {:.2} | {found}/{frames} | {} |",
            t / base,
            if err.is_nan() {
                "n/a (events)".to_string()
            } else {
                format!("{err:.3}")
            }
        );
    }
    Ok(())
}

mod calib;
mod events;
mod gt;
mod model;
mod synth;

use calib::*;
use events::*;
use gt::*;
use model::*;
use synth::*;
