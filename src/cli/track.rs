use std::collections::BTreeSet;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use nalgebra::Point2;
use rayon::prelude::*;

use crate::calib::track::{TrackOptions, TrackedFrame, interpolate_gaps, solve_frame};
use crate::camera::easymocap::read_rig;
use crate::imageio::read_gray;
use crate::synth::board::{iso_to_rows, rows_to_iso};
use crate::target::Target;
use crate::target::detect::detect_board;

/// Track the head board in a calibrated rig and write the headset trajectory.
#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  hmdkit track --rig capture/ --target head.yaml --hmd hmd.yaml -o trajectory.csv --fps 25\n\n\
capture/ is in EasyMocap layout: intri.yml, extri.yml, images/<camera>/<frame>.jpg. Writes one \
row per frame: frame, time_s, status (solved / interpolated / too_few_views / failed), views, \
residual_px, M_WC = T_head_from_world and M_WE = T_event_from_world (row-major 4x4, metres). \
.json output by extension."
)]
pub struct Args {
    /// Capture folder (intri.yml, extri.yml, images/<camera>/).
    #[arg(long)]
    rig: PathBuf,
    /// Head-board target.
    #[arg(long)]
    target: PathBuf,
    /// Hand-eye result (`hmdkit handeye`).
    #[arg(long)]
    hmd: PathBuf,
    #[arg(short, long)]
    out: PathBuf,
    /// Frame rate of the recording (for time_s).
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    #[arg(long, default_value_t = 2)]
    min_views: usize,
    /// Interpolate gaps of at most this many frames.
    #[arg(long, default_value_t = 5)]
    max_gap: usize,
    /// Also write an MCAP file of foxglove.FrameTransform messages (world -> head_board,
    /// world -> event_camera) for Foxglove.
    #[arg(long)]
    mcap: Option<PathBuf>,
}

pub fn run(a: Args, quiet: bool) -> Result<()> {
    let rig = read_rig(&a.rig.join("intri.yml"), &a.rig.join("extri.yml"))?;
    let target = Target::load(&a.target)?;
    let hmd: serde_yaml_ng::Value = serde_yaml_ng::from_str(
        &std::fs::read_to_string(&a.hmd)
            .with_context(|| format!("{}: cannot read", a.hmd.display()))?,
    )
    .with_context(|| format!("{}: not a YAML file", a.hmd.display()))?;
    let m: [[f64; 4]; 4] = serde_yaml_ng::from_value(hmd["T_event_from_head"].clone())
        .with_context(|| {
            format!(
                "{}: no 4x4 T_event_from_head (write it with hmdkit handeye)",
                a.hmd.display()
            )
        })?;
    if m.iter().flatten().any(|x| !x.is_finite()) {
        bail!(
            "{}: T_event_from_head contains a non-finite number",
            a.hmd.display()
        );
    }
    let t_event_from_head = rows_to_iso(&m);
    let images = a.rig.join("images");
    if !images.is_dir() {
        if a.rig.join("videos").is_dir() {
            bail!(
                "{}: video input is not supported yet; extract frames first, e.g. ffmpeg -i videos/01.mp4 images/01/%06d.jpg",
                a.rig.display()
            );
        }
        bail!("{}: no images/ folder", a.rig.display());
    }
    // Frames: every file stem seen by any camera.
    let mut stems = BTreeSet::new();
    let mut files = Vec::new();
    for cam in &rig {
        let dir = images.join(&cam.name);
        let list = if dir.is_dir() {
            crate::calib::pipeline::list_images(&dir)?
        } else {
            Vec::new()
        };
        for f in &list {
            stems.insert(
                f.file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default(),
            );
        }
        files.push(list);
    }
    if stems.is_empty() {
        bail!("{}: no camera folder holds any image", images.display());
    }
    let stems: Vec<String> = stems.into_iter().collect();
    let jobs: Vec<(usize, usize, PathBuf)> = files
        .iter()
        .enumerate()
        .flat_map(|(ci, list)| list.iter().map(move |f| (ci, f.clone())))
        .map(|(ci, f)| {
            let stem = f
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            (stems.binary_search(&stem).expect("stem listed"), ci, f)
        })
        .collect();
    let pb = crate::util::progress(jobs.len() as u64, "detecting", quiet);
    // (frame, camera, corners if found).
    type Found = (usize, usize, Option<Vec<Point2<f64>>>);
    let detected: Vec<Found> = jobs
        .par_iter()
        .map(|(fi, ci, f)| {
            let img = read_gray(f)?;
            let d = detect_board(&img, &target)?;
            pb.inc(1);
            Ok((*fi, *ci, d.map(|d| d.corners)))
        })
        .collect::<Result<_>>()?;
    pb.finish_and_clear();
    let board = target.corners_board();
    let opts = TrackOptions {
        min_views: a.min_views,
        max_gap: a.max_gap,
        ..Default::default()
    };
    let mut frames: Vec<TrackedFrame> = (0..stems.len())
        .into_par_iter()
        .map(|fi| {
            let obs: Vec<(usize, Vec<Point2<f64>>)> = detected
                .iter()
                .filter(|d| d.0 == fi)
                .filter_map(|d| d.2.clone().map(|c| (d.1, c)))
                .collect();
            let mut obs = obs;
            obs.sort_by_key(|o| o.0);
            match solve_frame(&rig, &board, &obs, &opts) {
                Ok((pose, used, rms)) => TrackedFrame {
                    frame: fi,
                    t_world_from_board: Some(pose),
                    views: used.iter().map(|i| rig[*i].name.clone()).collect(),
                    residual_px: rms,
                    status: "solved".into(),
                },
                Err(e) => TrackedFrame {
                    frame: fi,
                    t_world_from_board: None,
                    views: obs.iter().map(|o| rig[o.0].name.clone()).collect(),
                    residual_px: f64::NAN,
                    status: if obs.len() < opts.min_views {
                        "too_few_views".into()
                    } else {
                        format!("failed: {e:#}")
                    },
                },
            }
        })
        .collect();
    interpolate_gaps(&mut frames, opts.max_gap);
    let is_json = a
        .out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    let mut csv = String::from("frame,name,time_s,status,views,residual_px");
    for p in ["M_WC", "M_WE"] {
        for r in 0..4 {
            for c in 0..4 {
                csv += &format!(",{p}_{r}{c}");
            }
        }
    }
    csv.push('\n');
    let mut json = Vec::new();
    for f in &frames {
        let (wc, we) = match f.t_world_from_board {
            Some(p) => {
                let wc = p.inverse();
                (
                    Some(iso_to_rows(&wc)),
                    Some(iso_to_rows(&(t_event_from_head * wc))),
                )
            }
            None => (None, None),
        };
        let time = f.frame as f64 / a.fps;
        csv += &format!(
            "{},{},{time:.6},{},{},{}",
            f.frame,
            stems[f.frame],
            f.status.replace(',', ";"),
            f.views.join(" "),
            f.residual_px
        );
        for m in [wc, we] {
            for r in 0..4 {
                for c in 0..4 {
                    csv += &match m {
                        Some(m) => format!(",{}", m[r][c]),
                        None => ",".into(),
                    };
                }
            }
        }
        csv.push('\n');
        json.push(serde_json::json!({"frame": f.frame, "name": stems[f.frame], "time_s": time, "status": f.status, "views": f.views, "residual_px": if f.residual_px.is_finite() { Some(f.residual_px) } else { None }, "M_WC": wc, "M_WE": we}));
    }
    let text = if is_json {
        serde_json::to_string_pretty(&json)?
    } else {
        csv
    };
    if let Some(path) = &a.mcap {
        let mut tfs = Vec::new();
        for f in &frames {
            let Some(t_world_from_head) = f.t_world_from_board else {
                continue;
            };
            let t_ns = (f.frame as f64 / a.fps * 1e9).round() as u64;
            tfs.push(crate::export::mcap::Transform {
                t_ns,
                parent: "world",
                child: "head_board",
                t_parent_from_child: t_world_from_head,
            });
            tfs.push(crate::export::mcap::Transform {
                t_ns,
                parent: "world",
                child: "event_camera",
                t_parent_from_child: t_world_from_head * t_event_from_head.inverse(),
            });
        }
        crate::export::mcap::write_transforms(path, &tfs)?;
    }
    crate::util::write_atomic(&a.out, text.as_bytes())?;
    let solved = frames.iter().filter(|f| f.status == "solved").count();
    let interp = frames.iter().filter(|f| f.status == "interpolated").count();
    println!(
        "{} frames: {solved} solved, {interp} interpolated, {} without a pose; wrote {}",
        frames.len(),
        frames.len() - solved - interp,
        a.out.display()
    );
    Ok(())
}
