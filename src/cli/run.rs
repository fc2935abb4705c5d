use std::path::PathBuf;

use anyhow::{Context, Result, bail};

use crate::events::lnes::{LnesSpec, Stride};
use crate::infer::output::PoseWriter;
use crate::infer::runner::{RunOptions, RunStats};
use crate::util::quantile;

/// 3D pose from an event recording through an ONNX model, window by window.
#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  hmdkit run --model fixtures/model/eventego3d_random.onnx \
--events recording.aedat4 --out poses.jsonl --mcap poses.mcap --realtime\n\n\
The model must follow hmdkit's contract (docs/model.md; export one with tools/export_onnx.py). \
Windows of --window-ms (33 ms) are cut from the first event: non-overlapping by default, or one \
every --stride-ms or every --stride-events events. Each window with events gives one line \
{\"t_us\": end of the window, \"events\": n, \"j3d\": 16 x 3 metres, camera frame: x right, \
y down, z forward} (plus \"j2d\" pixels with \
--calib); windows with no events give none. The recurrent state is reset after a pause in the \
events longer than --reset-gap-ms. --realtime replays the file at recorded speed and drops \
windows (counted) when the model falls behind; live sources (tcp://host:port for DV's network \
stream, - for stdin) are read on their own thread and drop windows the same way, never \
waiting for the model. A live stream that disconnects ends the run cleanly (with a message), \
or with --reconnect-s is reconnected. --out - writes JSON lines to stdout. --overlay DIR (with \
--calib) renders each pose over its LNES frame as DIR/<window>.png. --live serves every pose to \
the Foxglove app as it is written (ws://127.0.0.1:8765 by default). Rate, \
latency percentiles and dropped windows are printed at the end (stderr).\n\n\
A network trained with the authors' code outputs joints rotated 180 deg about x (their loader \
rotates the ground truth before training); tools/export_onnx.py records this in the model's \
hmdkit.j3d_frame metadata, and a model without that entry is taken the same way. See \
--j3d-frame and docs/model.md."
)]
pub struct Args {
    /// ONNX model (hmdkit's contract).
    #[arg(long)]
    model: PathBuf,
    /// Events: a recording (.aedat4, .raw, .mcap, .h5), `tcp://host:port` (DV's network
    /// stream) or `-` (AEDAT 4 or EVT 3.0 bytes on stdin).
    #[arg(long)]
    events: String,
    /// After a live TCP stream disconnects, keep trying to reconnect for this many seconds
    /// (default: end cleanly at the disconnect; at most a day).
    #[arg(long, value_parser = parse_reconnect_s)]
    reconnect_s: Option<f64>,
    /// Threads for the model. tract: 1 runs it whole; 2 or more run the recurrent half of
    /// each window beside the pose half of the window before, or the model whole on these
    /// threads, as --mode chooses (a model that does not split always runs whole). ort: the
    /// intra-op pool.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Inference engine: tract (built in), or ort (onnxruntime; needs a build with
    /// `--features ort` and ORT_DYLIB_PATH naming libonnxruntime.so).
    #[arg(long, default_value = "tract")]
    backend: String,
    /// Poses: .jsonl (JSON lines) or .csv; `-` for JSON lines on stdout.
    #[arg(long)]
    out: PathBuf,
    /// Also write an MCAP file for Foxglove (skeleton, LNES image, transform).
    #[arg(long)]
    mcap: Option<PathBuf>,
    /// Camera calibration: adds 2D joints (pixels, sensor resolution).
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Render each pose over its LNES frame as PNGs into this folder (needs --calib).
    #[arg(long)]
    overlay: Option<PathBuf>,
    /// Serve the poses live over the Foxglove WebSocket protocol on HOST:PORT (default
    /// 127.0.0.1:8765, this machine only; 0.0.0.0:8765 opens it to the network, port 0 picks a
    /// free one): skeleton, LNES image with the 2D joints, rate and latency (docs/model.md).
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    live: Option<String>,
    /// LNES window length, milliseconds.
    #[arg(long, default_value_t = 33.0, value_parser = super::parse_ms)]
    window_ms: f64,
    /// A window every this many milliseconds (overlapping when shorter than the window).
    #[arg(long, conflicts_with = "stride_events", value_parser = super::parse_ms)]
    stride_ms: Option<f64>,
    /// A window every this many events (the authors cut one every 8192).
    #[arg(long)]
    stride_events: Option<usize>,
    /// Reset the recurrent state after a pause in the events longer than this, milliseconds.
    #[arg(long, default_value_t = 100.0, value_parser = super::parse_ms)]
    reset_gap_ms: f64,
    /// Replay at recorded speed; drop windows when inference is behind.
    #[arg(long)]
    realtime: bool,
    /// Sensor size WxH when the recording does not declare one.
    #[arg(long, default_value = "640x480")]
    sensor: String,
    /// The frame of the model's j3d output: `camera` (x right, y down, z forward) or
    /// `eventego3d-training` (x right, y up, z backward, what a network trained with the
    /// authors' code predicts). Default: the model's `hmdkit.j3d_frame` metadata, and the
    /// training frame for a model without it. Poses are always written in the camera frame.
    #[arg(long)]
    j3d_frame: Option<crate::infer::J3dFrame>,
    /// `latency`: each pose is written the moment its step ends (the default for live input
    /// and --realtime; the model runs whole, or as two pipelined halves when windows overlap
    /// or are counted in events, so that 140 poses/s keep up); `throughput`: the two halves,
    /// a pose written once the next window has started, so that they always overlap (the
    /// default for files read offline).
    #[arg(long)]
    mode: Option<crate::infer::runner::Mode>,
    /// Print the end-of-run figures as one JSON object on stderr instead of text: poses,
    /// poses/s, windows dropped and empty, step and latency distributions (p50, p90, p99,
    /// max, milliseconds), events dropped.
    #[arg(long)]
    json_stats: bool,
}

/// The most model threads `--threads` takes: beyond any machine's cores, so that a mistyped
/// count is refused instead of spawning a thread pool that size.
const MAX_THREADS: usize = 1024;

/// `--reconnect-s`: seconds from 0 to a day.
fn parse_reconnect_s(s: &str) -> Result<f64, String> {
    super::number_within(s, 0.0, 86_400.0, "seconds from 0 to 86400 (a day)")
}

pub fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s
        .split_once('x')
        .with_context(|| format!("--sensor {s:?}: expected WxH, e.g. 640x480"))?;
    let p = |v: &str| {
        v.parse::<u32>()
            .ok()
            .filter(|v| *v > 0)
            .with_context(|| format!("--sensor {s:?}: expected WxH, e.g. 640x480"))
    };
    let size = (p(w)?, p(h)?);
    crate::camera::check_image_size(size).with_context(|| format!("--sensor {s:?}"))?;
    Ok(size)
}

/// p50, p90, p99 and max of `v`, milliseconds.
fn distribution(v: &[f64]) -> serde_json::Value {
    serde_json::json!({
        "p50": quantile(v, 0.5),
        "p90": quantile(v, 0.9),
        "p99": quantile(v, 0.99),
        "max": v.iter().copied().fold(0.0, f64::max),
    })
}

/// The end-of-run figures as JSON.
pub fn stats_json(
    s: &RunStats,
    backend: &dyn crate::infer::Backend,
    mode: crate::infer::runner::Mode,
) -> String {
    serde_json::json!({
        "backend": backend.name(),
        "mode": format!("{mode:?}").to_lowercase(),
        "pipelined": backend.pipelined(),
        "poses": s.steps,
        "wall_s": s.wall_s,
        "poses_per_s": s.steps as f64 / s.wall_s.max(1e-9),
        "step_ms": distribution(&s.step_ms),
        "latency_ms": distribution(&s.latency_ms),
        "windows_dropped": s.dropped,
        "windows_empty": s.empty,
        "state_resets": s.resets,
        "events": s.events,
        "events_dropped": {
            "outside_sensor": s.out_of_sensor,
            "non_monotonic": s.non_monotonic,
            "corrupt_timestamp": s.implausible_time,
        },
        "stopped": s.stopped,
    })
    .to_string()
}

pub fn print_stats(s: &RunStats, backend: &dyn crate::infer::Backend) {
    eprintln!(
        "{} poses in {:.2} s: {:.1} poses/s ({}{}); model {:.2} ms median per step \
         (p90 {:.2}, p99 {:.2})",
        s.steps,
        s.wall_s,
        s.steps as f64 / s.wall_s.max(1e-9),
        backend.name(),
        if backend.pipelined() {
            ", two halves pipelined"
        } else {
            ""
        },
        quantile(&s.step_ms, 0.5),
        quantile(&s.step_ms, 0.9),
        quantile(&s.step_ms, 0.99)
    );
    eprintln!(
        "latency (window complete -> pose written): p50 {:.2} ms, p90 {:.2} ms, p99 {:.2} ms, \
         max {:.2} ms",
        quantile(&s.latency_ms, 0.5),
        quantile(&s.latency_ms, 0.9),
        quantile(&s.latency_ms, 0.99),
        s.latency_ms.iter().copied().fold(0.0, f64::max)
    );
    eprintln!(
        "{} events; windows: {} dropped (behind real time), {} empty (no pose); {} state \
         resets after gaps; events dropped: {} outside the sensor, {} non-monotonic, {} with \
         a corrupt timestamp",
        s.events,
        s.dropped,
        s.empty,
        s.resets,
        s.out_of_sensor,
        s.non_monotonic,
        s.implausible_time
    );
    if let Some(why) = &s.stopped {
        log::warn!("the recording ended early: {why}");
    }
}

pub fn run(a: Args) -> Result<()> {
    let stride = match (a.stride_ms, a.stride_events) {
        (Some(ms), _) => Stride::Time((ms * 1e3).round() as i64),
        (None, Some(0)) => bail!("--stride-events must be at least 1"),
        (None, Some(n)) => Stride::Events(n),
        (None, None) => Stride::Window,
    };
    let opts = RunOptions {
        spec: LnesSpec {
            sensor: parse_size(&a.sensor)?,
            window_us: (a.window_ms * 1e3).round() as i64,
            ..LnesSpec::eventego3d()
        },
        stride,
        reset_gap_us: (a.reset_gap_ms * 1e3).round() as i64,
        realtime: a.realtime,
        j3d_frame: a.j3d_frame,
        mode: a.mode,
        ..RunOptions::default()
    };
    let camera = match &a.calib {
        Some(p) => Some(crate::camera::formats::read_camera(p, None)?.0),
        None => None,
    };
    anyhow::ensure!(
        (1..=MAX_THREADS).contains(&a.threads),
        "--threads must be from 1 to {MAX_THREADS}, got {}",
        a.threads
    );
    let reconnect = a.reconnect_s.map(std::time::Duration::from_secs_f64);
    let (source, live) = crate::events::open_source(&a.events, reconnect)?;
    let opts = RunOptions { live, ..opts };
    let mut backend =
        crate::infer::load_backend(&a.backend, &a.model, a.threads, opts.pipelined())?;
    if a.j3d_frame.is_none() && !backend.contract().j3d_frame_declared {
        eprintln!(
            "note: {} declares no {} metadata: its joints are taken as the EventEgo3D++ \
             training frame (y up, z backward) and turned into the camera frame (y down, z \
             forward); give --j3d-frame camera if the model already outputs that",
            a.model.display(),
            crate::infer::contract::J3D_FRAME_KEY
        );
    }
    let sensor = source.sensor_size().unwrap_or(opts.spec.sensor);
    if source.sensor_size().is_none() {
        eprintln!(
            "note: {} declares no sensor size: taking {}x{} (--sensor)",
            a.events, sensor.0, sensor.1
        );
    }
    if let (Some(cam), Some(path)) = (&camera, &a.calib) {
        let size = crate::camera::CameraModel::image_size(cam);
        anyhow::ensure!(
            size == sensor,
            "{}: the camera is {}x{} but the events come from a {}x{} sensor ({}); 2D joints \
             would land outside the image: give the calibration of this sensor (or --sensor \
             for a recording that declares none)",
            path.display(),
            size.0,
            size.1,
            sensor.0,
            sensor.1,
            if source.sensor_size().is_some() {
                "declared by the recording"
            } else {
                "--sensor"
            }
        );
    }
    let mut out = PoseWriter::create(&a.out, a.mcap.as_deref(), camera)?;
    if let Some(dir) = &a.overlay {
        out = out.with_overlay(dir, sensor)?;
    }
    if let Some(addr) = &a.live {
        let (with_live, url) = out.with_live(addr, sensor)?;
        out = with_live;
        eprintln!("live view: {url} (Foxglove: Open connection, Foxglove WebSocket)");
    }
    let stats = crate::infer::runner::run_stream(source, backend.as_mut(), opts, &mut |w, o| {
        out.write(w, o)
    })
    .with_context(|| a.events.clone())?;
    if stats.steps == 0 {
        bail!("{}: no window held events; nothing was written", a.events);
    }
    out.finish()?;
    if a.json_stats {
        eprintln!("{}", stats_json(&stats, backend.as_ref(), opts.mode()));
    } else {
        print_stats(&stats, backend.as_ref());
    }
    Ok(())
}
