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
}

use crate::util::median;

pub fn run(c: Command, quiet: bool) -> Result<()> {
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
    let images: Vec<_> = files.iter().map(|p| read_gray(p)).collect::<Result<_>>()?;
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
    println!(
        "intrinsics, {frames} {} 640x480 frames, {repeats} repeats, medians, {} threads",
        if events { "event-slide" } else { "plain" },
        rayon::current_num_threads()
    );
    println!("| stage | seconds |\n|---|---|");
    println!(
        "| read | {:.3} |\n| detect | {:.3} |\n| calibrate | {:.3} |\n| total wall | {:.3} |",
        median(&read),
        median(&det),
        median(&cal),
        median(&wall)
    );
    println!();
    println!(
        "| detector | detect s | ratio to baseline | boards found | mean corner error vs truth, px |\n|---|---|---|---|---|"
    );
    let base = rows[1].1;
    for (name, t, found, err) in &rows {
        println!(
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

fn bench_track(frames: usize, repeats: usize) -> Result<()> {
    use crate::calib::model::DiffCamera;
    use crate::calib::track::{TrackOptions, solve_frame, solve_frame_lm};
    use crate::camera::CameraModel;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    use std::sync::Arc;
    if repeats == 0 || frames == 0 {
        bail!("--frames and --repeats must be at least 1");
    }
    let studio = crate::synth::studio::Studio::reference();
    let rig = studio.rig(6);
    let cams: Vec<Arc<DiffCamera>> = rig
        .iter()
        .map(|r| Arc::new(DiffCamera::of(&Camera::Pinhole(r.camera.clone()))))
        .collect();
    let board = studio.head.corners_board();
    let noise = Normal::new(0.0, 0.3).expect("sigma");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let base = studio.t_world_from_event * studio.t_event_from_head;
    let obs: Vec<Vec<(usize, Vec<Point2<f64>>)>> = (0..frames)
        .map(|k| {
            let t = k as f64 * 0.01;
            let pose = Isometry3::from_parts(
                Translation3::new(0.1 * t.sin(), 0.05 * t.cos(), 0.0),
                UnitQuaternion::from_euler_angles(0.05 * t, 0.0, 0.1 * t.sin()),
            ) * base;
            rig.iter()
                .enumerate()
                .filter_map(|(ci, r)| {
                    let tc = r.t_camera_from_world * pose;
                    let c: Option<Vec<Point2<f64>>> = board
                        .iter()
                        .map(|p| {
                            r.camera
                                .project(&(tc * p).coords)
                                .filter(|q| r.camera.in_image(q))
                                .map(|q| {
                                    Point2::new(
                                        q.x + noise.sample(&mut rng),
                                        q.y + noise.sample(&mut rng),
                                    )
                                })
                        })
                        .collect();
                    c.map(|c| (ci, c))
                })
                .collect()
        })
        .collect();
    let opts = TrackOptions::default();
    let (mut multi, mut multi_lm, mut single) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..repeats {
        let t = std::time::Instant::now();
        let n = obs
            .par_iter()
            .filter(|o| solve_frame(&rig, &board, o, &opts).is_ok())
            .count();
        multi.push(frames as f64 / t.elapsed().as_secs_f64());
        if n != frames {
            bail!("{} of {frames} frames failed", frames - n);
        }
        let t = std::time::Instant::now();
        obs.par_iter().for_each(|o| {
            let _ = solve_frame_lm(&rig, &cams, &board, o, &opts);
        });
        multi_lm.push(frames as f64 / t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        obs.par_iter().for_each(|o| {
            let (ci, c) = &o[0];
            let _ =
                crate::calib::pnp::board_pose(&Camera::Pinhole(rig[*ci].camera.clone()), &board, c);
        });
        single.push(frames as f64 / t.elapsed().as_secs_f64());
    }
    let (m, l, s) = (median(&multi), median(&multi_lm), median(&single));
    println!(
        "track, {frames} frames x 6 cameras ({} corners per view), {repeats} repeats, medians, {} threads",
        board.len(),
        rayon::current_num_threads()
    );
    println!("| solve | frames/s | ratio to baseline |\n|---|---|---|");
    println!(
        "| multi-view PnP, 6 views, analytic Gauss-Newton (hmdkit track) | {m:.0} | {:.2} |",
        m / l
    );
    println!(
        "| baseline: multi-view PnP, 6 views, shared LM core (previous version) | {l:.0} | 1.00 |"
    );
    println!(
        "| single-view PnP, 1 view, shared LM core | {s:.0} | {:.2} |",
        s / l
    );
    Ok(())
}

fn bench_capture(frames: usize, repeats: usize, quiet: bool) -> Result<()> {
    use crate::calib::capture::{CaptureOptions, detect_capture};
    use crate::calib::track::{TrackOptions, track_frames};
    if repeats == 0 || frames == 0 {
        bail!("--frames and --repeats must be at least 1");
    }
    let studio = crate::synth::studio::Studio::reference();
    let dir = tempfile::tempdir()?;
    let truth: Vec<_> = (0..frames).map(|k| studio.head_trajectory(k)).collect();
    let t = std::time::Instant::now();
    let rig = studio.write_capture(6, &truth, dir.path(), 1, false)?;
    if !quiet {
        eprintln!(
            "rendered {} images in {:.1} s",
            6 * frames,
            t.elapsed().as_secs_f64()
        );
    }
    let board = studio.head.corners_board();
    let mut rates = [Vec::new(), Vec::new()];
    let mut posed = [0, 0];
    for _ in 0..repeats {
        for (i, roi) in [true, false].into_iter().enumerate() {
            let t = std::time::Instant::now();
            let c = detect_capture(
                dir.path(),
                &rig,
                &studio.head,
                &CaptureOptions { roi, quiet: true },
            )?;
            let f = track_frames(&rig, &board, &c.observations, &TrackOptions::default());
            rates[i].push(frames as f64 / t.elapsed().as_secs_f64());
            posed[i] = f.iter().filter(|f| f.t_world_from_board.is_some()).count();
        }
    }
    let (a, b) = (median(&rates[0]), median(&rates[1]));
    println!(
        "capture, {frames} frames x 6 cameras (1920x1080 PNG), {repeats} repeats, medians, {} threads",
        rayon::current_num_threads()
    );
    println!(
        "| pipeline | frames/s | images/s | frames posed | ratio to baseline |\n|---|---|---|---|---|"
    );
    println!(
        "| hmdkit track (search near the previous board) | {a:.2} | {:.1} | {} | {:.2} |",
        6.0 * a,
        posed[0],
        a / b
    );
    println!(
        "| baseline: every frame searched whole | {b:.2} | {:.1} | {} | 1.00 |",
        6.0 * b,
        posed[1]
    );
    Ok(())
}

/// World vertices, the 16 world joints and `M_WE` of one frame.
type PosedFrame = (
    Vec<nalgebra::Point3<f64>>,
    Vec<Option<nalgebra::Point3<f64>>>,
    nalgebra::Isometry3<f64>,
);

fn bench_gt(
    frames: usize,
    repeats: usize,
    root: &std::path::Path,
    smpl_model: Option<&std::path::Path>,
) -> Result<()> {
    use crate::body::skeleton::{Source, smpl24};
    use crate::gt::mask::{mask_by_ray_casting, rasterize_mask};
    use crate::gt::transform::ego_joints;
    use crate::gt::visibility::{BodyMesh, BodyParts, serving_parts_of_joints};
    use crate::synth::body::{headset_view, smpl_sized_body};
    use nalgebra::Point3;
    if repeats == 0 || frames == 0 {
        bail!("--frames and --repeats must be at least 1");
    }
    let camera = read_camera(
        &root.join("fixtures/cameras/eventego3d-intrinsics.json"),
        None,
    )?
    .0;
    let model = match smpl_model {
        Some(p) => crate::body::smpl::SmplModel::load(p)?,
        None => smpl_sized_body(),
    };
    let parts = BodyParts::from_weights(&model);
    let view = headset_view();
    // World-frame bodies (the walking sequence), posed once.
    let bodies: Vec<PosedFrame> = (0..frames)
        .into_par_iter()
        .map(|k| {
            let (pose, _, _) = crate::synth::sequence::body_at(k);
            let world = crate::synth::sequence::t_world_from_body(k);
            let p = model.forward(&pose, &[]).expect("valid pose");
            let verts = p.vertices.iter().map(|v| world * v).collect();
            let joints = smpl24()
                .sources
                .iter()
                .map(|s| match s {
                    Source::Joint(j) => Some(world * p.joints[*j]),
                    Source::Mean(_) => None,
                })
                .collect();
            (verts, joints, view * world.inverse())
        })
        .collect();
    let serving = serving_parts_of_joints();
    // One frame's work; `mesh` is refitted when given, else rebuilt.
    let work = |k: usize, mesh: &mut Option<BodyMesh>, refit: bool, mask: u8| -> usize {
        let (verts, joints, m_we) = &bodies[k];
        let cam_verts: Vec<Point3<f64>> = verts.iter().map(|v| m_we * v).collect();
        let ego = ego_joints(&camera, m_we, joints, 95.0);
        match (refit, mesh.as_mut()) {
            (true, Some(m)) => m.set_vertices(&cam_verts).expect("same count"),
            _ => *mesh = Some(BodyMesh::new(&cam_verts, &model.faces).expect("mesh")),
        }
        let m = mesh.as_ref().expect("built");
        let js: Vec<(Option<Point3<f64>>, u32)> = ego
            .iter()
            .zip(&serving)
            .map(|(e, s)| (e.p_camera, *s))
            .collect();
        let vis = m.joint_visibility(&cam_verts, &parts, &js);
        let px = match mask {
            1 => rasterize_mask(&camera, &cam_verts, &model.faces).count(),
            2 => mask_by_ray_casting(&camera, m).count(),
            _ => 0,
        };
        vis.iter().filter(|v| **v == Some(true)).count() + px
    };
    let rate = |refit: bool, mask: u8, n: usize| -> f64 {
        let t = std::time::Instant::now();
        let s: usize = (0..n)
            .into_par_iter()
            .map_init(|| None, |mesh, k| work(k, mesh, refit, mask))
            .sum();
        std::hint::black_box(s);
        n as f64 / t.elapsed().as_secs_f64()
    };
    // The per-pixel ray cast is slow: it runs on a tenth of the frames.
    let ref_frames = (frames / 10).max(2);
    let mut r = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];
    for _ in 0..repeats {
        r[0].push(rate(true, 0, frames));
        r[1].push(rate(false, 0, frames));
        r[2].push(rate(true, 1, frames));
        r[3].push(rate(true, 2, ref_frames));
    }
    let m: Vec<f64> = r.iter().map(|v| median(v)).collect();
    println!(
        "gt, {frames} frames, body of {} vertices / {} faces, 640x480 headset model, {repeats} repeats, medians, {} threads",
        model.vertex_count(),
        model.faces.len(),
        rayon::current_num_threads()
    );
    println!("| stage | frames/s | ratio to baseline |\n|---|---|---|");
    println!(
        "| transform + 2D + 16-ray visibility, BVH refitted (hmdkit gt) | {:.0} | {:.2} |",
        m[0],
        m[0] / m[1]
    );
    println!(
        "| baseline: the same, mesh rebuilt every frame | {:.0} | 1.00 |",
        m[1]
    );
    println!(
        "| + 640x480 mask by rasterisation (hmdkit gt) | {:.0} | {:.1} |",
        m[2],
        m[2] / m[3]
    );
    println!(
        "| baseline: + mask by per-pixel ray casting ({ref_frames} frames) | {:.1} | 1.00 |",
        m[3]
    );
    Ok(())
}

/// The next state of a xorshift64 generator (the benchmarks' seeded synthetic data).
fn xorshift(s: &mut u64) -> u64 {
    *s ^= *s << 13;
    *s ^= *s >> 7;
    *s ^= *s << 17;
    *s
}

/// A 640x480 event at `t_us` from random bits: x, y and polarity from different bit ranges.
fn event_from_bits(r: u64, t_us: i64) -> crate::events::Event {
    crate::events::Event {
        t_us,
        x: (r % 640) as i16,
        y: ((r >> 20) % 480) as i16,
        on: (r >> 40) & 1 == 1,
    }
}

fn bench_events(n: usize, repeats: usize, recording: Option<&std::path::Path>) -> Result<()> {
    use crate::events::Event;
    use crate::events::aedat4::{Aedat4Reader, Compression, write_aedat4};
    use crate::events::lnes::{LnesSpec, LnesWriter, Stride, WindowCutter, windows};
    use std::io::Read;
    if repeats == 0 || n == 0 {
        bail!("--events and --repeats must be at least 1");
    }
    let mut s = 0x9e37_79b9u64;
    let mut t = 0i64;
    let events: Vec<Event> = (0..n)
        .map(|_| {
            let r = xorshift(&mut s);
            t += (r % 3) as i64 / 2;
            event_from_bits(r, t)
        })
        .collect();
    let file = write_aedat4(&events, (640, 480), Compression::Lz4, 8192)?;
    // The packets' compressed bytes, for the baseline.
    let mut packets = Vec::new();
    let mut at = {
        let h = u32::from_le_bytes(file[14..18].try_into().expect("4")) as usize;
        18 + h
    };
    while at + 8 <= file.len() {
        let size = i32::from_le_bytes(file[at + 4..at + 8].try_into().expect("4")) as usize;
        packets.push(&file[at + 8..at + 8 + size]);
        at += 8 + size;
    }
    let spec = LnesSpec::eventego3d();
    let mut frame = vec![0.0f32; spec.len()];
    let meps = |f: &mut dyn FnMut() -> usize| -> Vec<f64> {
        (0..repeats)
            .map(|_| {
                let t = std::time::Instant::now();
                let k = f();
                std::hint::black_box(k);
                n as f64 / t.elapsed().as_secs_f64() / 1e6
            })
            .collect()
    };
    let base = meps(&mut || {
        let mut buf = Vec::new();
        packets
            .iter()
            .map(|p| {
                buf.clear();
                lz4_flex::frame::FrameDecoder::new(*p)
                    .read_to_end(&mut buf)
                    .expect("valid")
            })
            .sum()
    });
    let lz4_own = meps(&mut || {
        let mut buf = Vec::new();
        packets
            .iter()
            .map(|p| {
                crate::events::lz4::decode_frames_into(p, &mut buf, usize::MAX).expect("valid")
            })
            .sum()
    });
    // Streaming, as `hmdkit run`'s reader does: one packet's events at a time.
    let dec = meps(&mut || {
        let mut r = Aedat4Reader::new(&file[..]).expect("valid");
        let (mut batch, mut k) = (Vec::new(), 0);
        while r.next_packet(&mut batch).expect("valid") {
            k += batch.len();
            batch.clear();
        }
        k
    });
    let ws = windows(&events, &spec, Stride::Window)?;
    let writer = LnesWriter::new(spec);
    let lnes = meps(&mut || {
        ws.iter()
            .map(|(_, r)| writer.frame(&events[r.clone()], &mut frame) as usize)
            .sum()
    });
    // Decode + LNES as `run`'s reader does it, over `bytes` until `n` events have passed.
    let decode_lnes = |bytes: &[u8]| -> usize {
        let (mut events, mut windows) = (0usize, 0usize);
        while events < n {
            let mut r = Aedat4Reader::new(bytes).expect("valid");
            let spec = LnesSpec {
                sensor: r.sensor_size().unwrap_or(spec.sensor),
                ..spec
            };
            let mut cutter = WindowCutter::new(spec, Stride::Window).expect("positive window");
            let writer = LnesWriter::new(spec);
            let mut emit = |_end: i64, w: &[Event]| {
                // A fresh frame per window, as `run`'s reader sends each one to the model.
                let mut f = vec![0.0f32; spec.len()];
                windows += writer.frame_on_zeros(w, &mut f) as usize;
                std::hint::black_box(&f);
                Ok(())
            };
            let before = events;
            while cutter
                .fill(|buf| r.next_packet(buf), &mut emit)
                .expect("valid")
            {}
            cutter.finish(&mut emit).expect("valid");
            events += cutter.events as usize;
            if events == before {
                break;
            }
        }
        std::hint::black_box(windows);
        events
    };
    let both = meps(&mut || decode_lnes(&file));
    let real = match recording {
        Some(p) => {
            let bytes =
                anyhow::Context::with_context(std::fs::read(p), || format!("{}", p.display()))?;
            anyhow::Context::with_context(Aedat4Reader::new(&bytes[..]), || {
                format!("{}", p.display())
            })?;
            // Events per second counted from what was read (whole passes over the file).
            let v: Vec<f64> = (0..repeats)
                .map(|_| {
                    let t = std::time::Instant::now();
                    let k = decode_lnes(&bytes);
                    k as f64 / t.elapsed().as_secs_f64() / 1e6
                })
                .collect();
            Some((p, v))
        }
        None => None,
    };
    println!(
        "events, {n} events ({:.1} s at 640x480, {} windows of 33 ms), LZ4 AEDAT 4 in memory, {repeats} repeats, medians, 1 thread",
        t as f64 * 1e-6,
        ws.len()
    );
    println!("| stage | M events/s | ratio to baseline |\n|---|---|---|");
    let b = median(&base);
    for (name, v) in [
        ("decode (AEDAT 4 -> events)", &dec),
        ("LNES frames of every window", &lnes),
        ("decode + LNES", &both),
    ] {
        println!("| {name} | {:.1} | {:.2} |", median(v), median(v) / b);
    }
    if let Some((p, v)) = &real {
        println!(
            "| decode + LNES of {} (repeated to {n} events) | {:.1} | {:.2} |",
            p.display(),
            median(v),
            median(v) / b
        );
    }
    println!(
        "| LZ4 decompression alone, hmdkit's frame reader (events::lz4) | {:.1} | {:.2} |",
        median(&lz4_own),
        median(&lz4_own) / b
    );
    println!(
        "| baseline: LZ4 decompression of the packets alone, lz4_flex's FrameDecoder | {b:.1} | 1.00 |"
    );
    Ok(())
}

/// 20 000 random 640x480 events per 33 ms, evenly spaced in time, for `windows` windows.
fn synthetic_events(windows: i64, s: &mut u64) -> Vec<crate::events::Event> {
    let mut events = Vec::new();
    for k in 0..windows {
        for i in 0..20_000i64 {
            events.push(event_from_bits(
                xorshift(s),
                k * 33_000 + i * 33_000 / 20_000,
            ));
        }
    }
    events
}

/// A synthetic recording of `windows` windows of 33 ms, 20 000 events each, into `path`.
fn synthetic_recording(path: &std::path::Path, windows: i64, s: &mut u64) -> Result<()> {
    let events = synthetic_events(windows, s);
    crate::util::write_atomic(
        path,
        &crate::events::aedat4::write_aedat4(
            &events,
            (640, 480),
            crate::events::aedat4::Compression::Lz4,
            8192,
        )?,
    )
}

/// `run --realtime` on a synthetic recording of `seconds`, in both loop modes, with windows of
/// 33 ms cut every 33 ms and every 7 ms (140 poses/s), then the same events live from a
/// loopback DV network stream (1 ms packets sent at their time, as `run --events tcp://..`
/// reads them, in the mode and model `run` picks): latency from a window's completion to
/// its pose written, as a distribution, beside the model's time per step.
fn bench_latency(model: &std::path::Path, threads: usize, seconds: f64) -> Result<()> {
    use crate::events::lnes::Stride;
    use crate::infer::runner::{Mode, RunOptions, run_stream};
    let dir = tempfile::tempdir()?;
    let rec = dir.path().join("realtime.aedat4");
    let (windows, seed) = ((seconds * 1e6 / 33_000.0).ceil() as i64, 0x9e37_79b9u64);
    synthetic_recording(&rec, windows, &mut seed.clone())?;
    println!(
        "\nreal-time replay, then live loopback TCP, of {seconds} s (20 000 events per 33 ms), tract with {threads} threads:\n\
         | mode | model | stride | poses/s | dropped | step ms p50 | latency ms p50 | p90 | p99 | max | p50 / step |\n\
         |---|---|---|---|---|---|---|---|---|---|---|"
    );
    for (stride, what) in [(Stride::Window, "33 ms"), (Stride::Time(7_000), "7 ms")] {
        for (mode, pipelined, live) in [
            (Mode::Latency, false, false),
            (Mode::Latency, true, false),
            (Mode::Throughput, true, false),
            (Mode::Latency, false, true),
        ] {
            let opts = RunOptions {
                stride,
                realtime: !live,
                live,
                mode: Some(mode),
                ..RunOptions::default()
            };
            // Live rows run what `run` would load; replay rows the model named.
            let pipelined = if live { opts.pipelined() } else { pipelined };
            let mut m = crate::infer::load_backend("tract", model, threads, pipelined)?;
            let (source, sender) = if live {
                let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
                let addr = format!("tcp://{}", listener.local_addr()?);
                // The replayed recording's events: the same seed.
                let events = synthetic_events(windows, &mut seed.clone());
                let sender = std::thread::spawn(move || -> Result<()> {
                    let (stream, _) = listener.accept()?;
                    stream.set_nodelay(true)?;
                    crate::events::live::serve_dv_stream(stream, &events, (640, 480), 1000)
                });
                (crate::events::open_source(&addr, None)?.0, Some(sender))
            } else {
                (crate::events::open(&rec)?, None)
            };
            let st = run_stream(source, m.as_mut(), opts, &mut |_, _| Ok(()))?;
            if let Some(sender) = sender {
                sender
                    .join()
                    .map_err(|_| anyhow::anyhow!("the loopback sender panicked"))??;
            }
            let step = median(&st.step_ms);
            let l = |q: f64| crate::util::quantile(&st.latency_ms, q);
            println!(
                "| {}{mode:?} | {} | {what} | {:.1} | {} | {step:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} |",
                if live { "live TCP, " } else { "" },
                if pipelined { "two halves" } else { "whole" },
                st.steps as f64 / st.wall_s,
                st.dropped,
                l(0.5),
                l(0.9),
                l(0.99),
                st.latency_ms.iter().copied().fold(0.0, f64::max),
                l(0.5) / step
            );
        }
    }
    Ok(())
}

fn bench_run(
    steps: usize,
    threads: usize,
    model: &std::path::Path,
    root: &std::path::Path,
    profile: bool,
) -> Result<()> {
    use crate::infer::Recurrence;
    use crate::infer::tract::TractModel;
    if steps < 3 || threads == 0 {
        bail!("--steps must be at least 3 and --threads at least 1");
    }
    let spec = crate::events::lnes::LnesSpec::eventego3d();
    // Seeded sparse frames: about 5 % of the cells set, as in a busy 33 ms window.
    let mut s = 0x2545_f491u64;
    let frames: Vec<Vec<f32>> = (0..8)
        .map(|_| {
            (0..spec.len())
                .map(|_| {
                    let r = xorshift(&mut s);
                    if r.is_multiple_of(20) {
                        (r >> 32) as f32 / u32::MAX as f32
                    } else {
                        0.0
                    }
                })
                .collect()
        })
        .collect();
    let mut tract = TractModel::load(model)?;
    if profile {
        return print_profile(&mut tract, &frames[0], steps);
    }
    // Median milliseconds between consecutive poses, after 3 warm-up steps: a step's time
    // for a backend that runs whole, the pipeline's period for one that overlaps steps.
    let time_steps = |m: &mut dyn crate::infer::Backend| -> Result<f64> {
        let mut rec = Recurrence::new(i64::MAX);
        let (mut ms, mut done, mut last) = (Vec::new(), 0usize, std::time::Instant::now());
        let mut pose = |done: &mut usize, last: &mut std::time::Instant| {
            if *done >= 3 {
                ms.push(last.elapsed().as_secs_f64() * 1e3);
            }
            *done += 1;
            *last = std::time::Instant::now();
        };
        for k in 0..steps + 3 {
            if rec.submit(m, &frames[k % frames.len()], 0, 0)?.is_some() {
                pose(&mut done, &mut last);
            }
            if rec.pending() > 1 {
                rec.receive(m)?;
                pose(&mut done, &mut last);
            }
        }
        while rec.pending() > 0 {
            rec.receive(m)?;
            pose(&mut done, &mut last);
        }
        Ok(median(&ms))
    };
    let load = |rewrite: bool, pipeline: bool, threads: usize| {
        TractModel::load_with(
            model,
            crate::infer::tract::LoadOptions {
                rewrite,
                pipeline,
                threads,
            },
        )
    };
    let plain = time_steps(&mut load(false, false, 1)?)?;
    let one = time_steps(&mut tract)?;
    let many = time_steps(&mut load(true, false, threads)?)?;
    let mut split = load(true, true, threads)?;
    let piped = split
        .is_split()
        .then(|| time_steps(&mut split))
        .transpose()?;
    // The pipeline's ceiling with these kernels: two whole one-thread models, each stepping
    // its own recurrence on its own core at once, so that both cores do a step's full work
    // with no waiting between halves (but sharing the caches, memory and clock).
    let mut pair = [load(true, false, 1)?, load(true, false, 1)?];
    let side_by_side = std::thread::scope(|s| -> Result<f64> {
        let time_steps = &time_steps;
        let runs: Vec<_> = pair
            .iter_mut()
            .map(|m| s.spawn(move || time_steps(m)))
            .collect();
        let ms = runs
            .into_iter()
            .map(|r| {
                r.join()
                    .map_err(|_| anyhow::anyhow!("a benchmark thread panicked"))?
            })
            .collect::<Result<Vec<f64>>>()?;
        Ok(median(&ms) / ms.len() as f64)
    })?;
    drop(pair);
    let r = tract.rewrites;
    println!("| engine | ms per pose (median of {steps}) | poses/s |\n|---|---|---|");
    println!(
        "| tract without hmdkit's kernels, 1 thread | {plain:.2} | {:.1} |",
        1e3 / plain
    );
    println!(
        "| tract, 1 thread ({} depthwise, {} stem, {} resize ({} fused), {} max-pool, {} PReLU ({} fused), {} 1x1-to-one-channel, {} other 1x1, {} dense 3x3, {} dense stride-2 ({} with their ReLU) nodes on hmdkit's kernels) | {one:.2} | {:.1} |",
        r.depthwise,
        r.stem,
        r.resize,
        r.resize_in_depthwise,
        r.maxpool,
        r.prelu,
        r.prelu_in_conv3x3,
        r.to_one_channel,
        r.pointwise,
        r.conv3x3,
        r.stride2,
        r.relu_in_stride2,
        1e3 / one
    );
    println!(
        "| tract, {threads} thread{} for matrix products | {many:.2} | {:.1} |",
        if threads == 1 { "" } else { "s" },
        1e3 / many
    );
    match piped {
        Some(p) => println!(
            "| tract, 2 threads: the recurrent half of step t + 1 beside the pose half of step t | {p:.2} | {:.1} |",
            1e3 / p
        ),
        None => println!("(the model does not split into a recurrent and a pose half)"),
    }
    println!(
        "| tract, 2 one-thread models stepping at once, one per core (ceiling of any split of the step over 2 threads with these kernels): time per step / 2 | {side_by_side:.2} | {:.1} |",
        1e3 / side_by_side
    );
    let script = root.join("tools/ort_bench.py");
    let ort = std::process::Command::new("python3")
        .arg(&script)
        .arg(model)
        .arg(steps.to_string())
        .arg("1")
        .arg(threads.to_string())
        .output();
    let mut best_ort = None;
    match ort {
        Ok(o) if o.status.success() => {
            for line in String::from_utf8_lossy(&o.stdout).lines() {
                let v: serde_json::Value = serde_json::from_str(line)?;
                let (n, m) = (
                    v["threads"].as_u64().unwrap_or(0),
                    v["median_ms"].as_f64().unwrap_or(f64::NAN),
                );
                println!("| onnxruntime, {n} thread(s) | {m:.2} | {:.1} |", 1e3 / m);
                best_ort = Some(best_ort.map_or(m, |b: f64| b.min(m)));
            }
        }
        _ => println!(
            "(onnxruntime baseline skipped: python3 cannot run {} with onnxruntime; pip install onnxruntime)",
            script.display()
        ),
    }
    #[cfg(feature = "ort")]
    if std::env::var_os("ORT_DYLIB_PATH").is_some() {
        for n in [1, threads] {
            let m = time_steps(&mut crate::infer::ort::OrtModel::load(model, n)?)?;
            println!(
                "| ort (Rust, hmdkit's backend), {n} thread(s) | {m:.2} | {:.1} |",
                1e3 / m
            );
        }
    }
    let best = one.min(many).min(piped.unwrap_or(f64::INFINITY));
    if let Some(b) = best_ort {
        println!(
            "tract's best is {:.2}x onnxruntime's best time per step (below 1 is faster)",
            best / b
        );
    }
    match &tract.multiply_adds {
        Some(counted) => print_roofline(counted, &[(1, one), (threads.max(2), best)]),
        None => println!("(roofline skipped: the model's multiply-adds could not be counted)"),
    }
    // End to end: a synthetic recording of 300 windows of 33 ms, 20 000 events each.
    let dir = tempfile::tempdir()?;
    let rec = dir.path().join("bench.aedat4");
    synthetic_recording(&rec, 300, &mut s)?;
    // `run` end to end on it, printing poses per second and the model's time per step.
    let poses = dir.path().join("poses.jsonl");
    let end_to_end = |m: &mut dyn crate::infer::Backend, what: &str| -> Result<()> {
        let mut out = crate::infer::output::PoseWriter::create(&poses, None, None)?;
        let stats = crate::infer::runner::run_stream(
            crate::events::open(&rec)?,
            m,
            crate::infer::runner::RunOptions::default(),
            &mut |w, o| out.write(w, o),
        )?;
        out.finish()?;
        println!(
            "end to end, {what} (decode, LNES, model, JSON lines; {} events in {} windows): {:.1} poses/s, model {:.2} ms median per step",
            stats.events,
            stats.steps,
            stats.steps as f64 / stats.wall_s,
            median(&stats.step_ms)
        );
        Ok(())
    };
    if piped == Some(best) {
        end_to_end(&mut split, "tract, 2 threads pipelined")?;
    } else if best == many {
        end_to_end(
            &mut load(true, false, threads)?,
            &format!("tract with {threads} threads"),
        )?;
    } else {
        end_to_end(&mut tract, "tract with 1 thread")?;
    }
    #[cfg(feature = "ort")]
    if std::env::var_os("ORT_DYLIB_PATH").is_some() {
        end_to_end(
            &mut crate::infer::ort::OrtModel::load(model, threads)?,
            &format!("ort with {threads} threads"),
        )?;
    }
    Ok(())
}

/// The model's multiply-adds per step against this CPU's measured FMA peak: the fastest any
/// engine computing the graph as written could go, and the share of it tract reached
/// (`measured`: thread count and tract's milliseconds per pose with that many).
fn print_roofline(counted: &crate::infer::roofline::MultiplyAdds, measured: &[(usize, f64)]) {
    use crate::infer::roofline::{MultiplyAdds, fma_lanes, fma_peak_per_thread};
    let total = counted.total() as f64;
    let kinds: Vec<String> = MultiplyAdds::KINDS
        .iter()
        .filter_map(|k| {
            let n = *counted.by_kind.get(k)?;
            Some(format!("{:.1} M in {k}", n as f64 / 1e6))
        })
        .collect();
    println!(
        "roofline: {:.1} M multiply-adds per step ({})",
        total / 1e6,
        kinds.join(", ")
    );
    println!(
        "| threads | FMA peak measured ({}-lane), G multiply-adds/s per thread | bound: ms per pose | bound: poses/s | tract, ms per pose | tract's share of the bound |\n|---|---|---|---|---|---|",
        fma_lanes()
    );
    for &(n, ms) in measured {
        let Some(peak) = fma_peak_per_thread(n) else {
            println!("(no AVX2 and FMA on this CPU: the FMA peak is not measured)");
            return;
        };
        let bound_ms = total / (peak * n as f64) * 1e3;
        println!(
            "| {n} | {:.2} | {bound_ms:.2} | {:.1} | {ms:.2} | {:.0} % |",
            peak / 1e9,
            1e3 / bound_ms,
            100.0 * bound_ms / ms
        );
    }
}

/// Tract's time per operator type and its 12 slowest nodes, milliseconds per step.
fn print_profile(
    tract: &mut crate::infer::tract::TractModel,
    lnes: &[f32],
    steps: usize,
) -> Result<()> {
    // The frame as input and as buffer, and a key of ones.
    let key = vec![1.0; crate::infer::contract::KEY_SHAPE.iter().product()];
    let recurrent = crate::infer::Backend::contract(tract).is_recurrent();
    let input = || crate::infer::StepInput {
        lnes,
        state: recurrent.then_some((lnes, &key[..])),
    };
    tract.profile_nodes(input(), 3)?;
    let nodes = tract.profile_nodes(input(), steps)?;
    let per = |s: f64| s * 1e3 / steps as f64;
    let total: f64 = nodes.iter().map(|n| n.2).sum();
    let mut by_op: std::collections::BTreeMap<&str, (f64, usize)> = Default::default();
    for (op, _, s) in &nodes {
        let e = by_op.entry(op.as_str()).or_default();
        e.0 += s;
        e.1 += 1;
    }
    let mut ops: Vec<_> = by_op.into_iter().collect();
    ops.sort_by(|a, b| b.1.0.total_cmp(&a.1.0));
    println!(
        "tract profile, 1 thread, mean of {steps} steps: {:.2} ms per step",
        per(total)
    );
    println!("| operator | nodes | ms per step | share |\n|---|---|---|---|");
    for (op, (s, n)) in ops {
        println!(
            "| {op} | {n} | {:.2} | {:.1} % |",
            per(s),
            100.0 * s / total
        );
    }
    if log::log_enabled!(log::Level::Debug) {
        for (op, name, s) in &nodes {
            log::debug!("{name}\t{op}\t{:.3}", per(*s));
        }
    }
    let mut slow = nodes.clone();
    slow.sort_by(|a, b| b.2.total_cmp(&a.2));
    println!("| slowest nodes | operator | ms per step |\n|---|---|---|");
    for (op, name, s) in slow.iter().take(12) {
        println!("| {name} | {op} | {:.2} |", per(*s));
    }
    Ok(())
}

/// The calibration benches' camera (the authors' headset) and board, from the fixtures.
fn headset_and_board(root: &std::path::Path) -> Result<(Camera, Target)> {
    let (camera, _) = read_camera(
        &root.join("fixtures/cameras/eventego3d-intrinsics.json"),
        None,
    )?;
    Ok((
        camera,
        Target::load(&root.join("calib_targets/fisheye2-6x8-117mm.yaml"))?,
    ))
}

/// `intrinsics --events` on a simulated session, stage by stage, against decoding alone.
fn bench_raw_session(
    slides: usize,
    repeats: usize,
    root: &std::path::Path,
    quiet: bool,
) -> Result<()> {
    use crate::calib::event_frames::EventFrameOptions;
    use crate::calib::pipeline::{calibrate_moments, detect_in_recording};
    if repeats == 0 || slides < 3 {
        bail!("--repeats must be at least 1 and --frames (slides) at least 3");
    }
    let (camera, target) = headset_and_board(root)?;
    let dir = tempfile::tempdir()?;
    let rec = dir.path().join("session.aedat4");
    let opts = BoardSetOptions {
        count: slides,
        seed: 1,
        max_off_axis_deg: 80.0,
        render: RenderOptions::default(),
        from_events: None,
        poses: None,
        close_ups: 0,
    };
    let (_, n) = crate::synth::write_raw_session(
        &camera,
        &target,
        &opts,
        &crate::synth::raw::RawOptions::default(),
        &rec,
        dir.path(),
        quiet,
    )?;
    let iopts = IntrinsicsOptions::default();
    let fo = EventFrameOptions::default();
    let (mut dec, mut wall, mut read, mut images, mut det, mut cal) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    let mut last = None;
    for _ in 0..repeats {
        let t = std::time::Instant::now();
        let _ = crate::events::stats_of_file(&rec, 100_000)?;
        dec.push(t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        let (mut d, r) = detect_in_recording(&rec, None, &target, &fo, None, true)?;
        let c = calibrate_moments(&rec, &mut d, &r, &target, &iopts)?;
        wall.push(t.elapsed().as_secs_f64());
        read.push(d.timings.read_s);
        images.push(r.reconstruct_s);
        det.push(d.timings.detect_s);
        cal.push(d.timings.calibrate_s);
        last = Some((d.views.len(), r.moments.len(), c));
    }
    let (found, moments, c) = last.expect("at least one repeat");
    let Camera::Scaramuzza(truth) = &camera else {
        bail!("bench camera must be Scaramuzza")
    };
    let cmp = crate::calib::compare_models(truth, &c.camera, 90.0)?;
    println!(
        "intrinsics --events on a simulated session: {slides} slides, {n} events, {moments} moments, board found in {found}; {repeats} repeats, medians, {} threads",
        rayon::current_num_threads()
    );
    println!(
        "  read {:.2} s, moments and images {:.2} s, detect {:.2} s, calibrate (with the bootstrap) {:.2} s; end to end {:.2} s",
        median(&read),
        median(&images),
        median(&det),
        median(&cal),
        median(&wall)
    );
    println!(
        "  baseline: decoding the recording alone (events info) {:.2} s; calibration takes {:.1}x that",
        median(&dec),
        median(&wall) / median(&dec)
    );
    println!(
        "  vs truth, rays up to 90 deg: mean {:.4} px, max {:.4} px after the best rotation",
        cmp.mean_px, cmp.max_px
    );
    Ok(())
}
