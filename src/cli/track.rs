use std::path::PathBuf;

use anyhow::Result;

use crate::camera::easymocap::read_rig;
use crate::extrinsics::capture::{CaptureOptions, detect_capture};
use crate::extrinsics::handeye::read_hmd;
use crate::extrinsics::track::{TrackOptions, track_frames};
use crate::extrinsics::trajectory::{rows_of, write_trajectory};
use crate::target::Target;

/// Track the head board in a calibrated rig and write the headset trajectory.
#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  hmdkit track --rig capture/ --target head.yaml --hmd hmd.yaml -o trajectory.csv --fps 25\n\n\
capture/ is in EasyMocap layout: intri.yml, extri.yml, and images/<camera>/<frame>.jpg or \
videos/<camera>.mp4 (also .avi, .mkv, .mov, .webm; frames numbered from 000000). Writes one row \
per frame: frame, name, time_s, status (solved / interpolated / too_few_views / failed), views, \
residual_px, M_WC = T_head_from_world and M_WE = T_event_from_world (row-major 4x4, metres). \
.json output by extension. Prints the time spent detecting and solving (--json: as one JSON object)."
)]
pub struct Args {
    /// Capture folder (intri.yml, extri.yml, images/<camera>/ or videos/<camera>.mp4).
    #[arg(long)]
    rig: PathBuf,
    /// Head-board target.
    #[arg(long)]
    target: PathBuf,
    /// Hand-eye result (`hmdkit handeye`).
    #[arg(long)]
    hmd: PathBuf,
    /// The trajectory to write: `.csv` or `.json` (per frame M_WC, M_WE, status, views).
    #[arg(short, long)]
    out: PathBuf,
    /// Frame rate of the recording (for time_s).
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Cameras that must see the head board for a frame to be solved.
    #[arg(long, default_value_t = 2)]
    min_views: usize,
    /// Interpolate gaps of at most this many frames.
    #[arg(long, default_value_t = 5)]
    max_gap: usize,
    /// Also write an MCAP file of foxglove.FrameTransform messages (world -> head_board,
    /// world -> event_camera) for Foxglove.
    #[arg(long)]
    mcap: Option<PathBuf>,
    /// Search every frame whole, instead of first near the board of the camera's previous
    /// frame (slower; the same result where both find the board).
    #[arg(long)]
    full_frame: bool,
    /// Print the summary as one JSON object on stdout (frames solved, interpolated and
    /// without a pose, images, seconds detecting and solving) instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args, quiet: bool) -> Result<()> {
    anyhow::ensure!(a.fps.is_finite() && a.fps > 0.0, "--fps must be positive");
    let mut rig = read_rig(&a.rig.join("intri.yml"), &a.rig.join("extri.yml"))?;
    let sized = crate::extrinsics::capture::fill_missing_sizes(&a.rig, &mut rig)?;
    if !sized.is_empty() && !quiet {
        eprintln!(
            "note: {} gives no H_/W_ for camera(s) {}: their size is taken from their first image",
            a.rig.join("intri.yml").display(),
            sized.join(", ")
        );
    }
    anyhow::ensure!(
        rig.len() >= a.min_views,
        "{}: the rig has {} camera(s), but each frame needs {} views (--min-views)",
        a.rig.join("intri.yml").display(),
        rig.len(),
        a.min_views
    );
    let target = Target::load(&a.target)?;
    let t_event_from_head = read_hmd(&a.hmd)?;
    let corners = detect_capture(
        &a.rig,
        &rig,
        &target,
        &CaptureOptions {
            roi: !a.full_frame,
            quiet,
        },
    )?;
    let opts = TrackOptions {
        min_views: a.min_views,
        max_gap: a.max_gap,
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let frames = track_frames(&rig, &target.corners_board(), &corners.observations, &opts);
    let solve_s = t.elapsed().as_secs_f64();
    let rows = rows_of(&frames, &corners.frames, a.fps, &t_event_from_head);
    if !rows.iter().any(|f| f.status == "solved") {
        let views: usize = corners.observations.iter().map(Vec::len).sum();
        anyhow::bail!(
            "{}: no frame has a pose: the board '{}' ({}x{} inner corners) was found in {views} of {} view(s), and a frame needs {} (--min-views); check the target file",
            a.rig.display(),
            target.name,
            target.inner_corners.rows,
            target.inner_corners.cols,
            corners.images,
            a.min_views
        );
    }
    if let Some(path) = &a.mcap {
        crate::export::mcap::write_trajectory(path, &rows)?;
    }
    write_trajectory(&a.out, &rows)?;
    let solved = rows.iter().filter(|f| f.status == "solved").count();
    let interp = rows.iter().filter(|f| f.status == "interpolated").count();
    if a.json {
        let v = serde_json::json!({
            "frames": rows.len(),
            "solved": solved,
            "interpolated": interp,
            "without_pose": rows.len() - solved - interp,
            "out": a.out.display().to_string(),
            "images": corners.images,
            "detect_s": corners.detect_s,
            "solve_s": solve_s,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "{} frames: {solved} solved, {interp} interpolated, {} without a pose; wrote {}",
        rows.len(),
        rows.len() - solved - interp,
        a.out.display()
    );
    println!(
        "{} images: detection {:.2} s, solve {:.3} s ({:.1} frames/s end to end)",
        corners.images,
        corners.detect_s,
        solve_s,
        rows.len() as f64 / (corners.detect_s + solve_s)
    );
    Ok(())
}
