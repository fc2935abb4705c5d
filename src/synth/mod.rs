//! Synthetic scenes with known truth: checkerboards rendered through any camera model,
//! and frames reconstructed from simulated events of a sliding board.

pub mod board;
pub mod body;
pub mod egocentric;
pub mod events;
pub mod raw;
pub mod sensor;
pub mod sequence;
pub mod stream;
pub mod studio;

pub use board::{
    BoardView, RenderOptions, random_board_poses, random_close_up_poses, render_board,
};

use std::path::Path;

use anyhow::{Result, bail};
use nalgebra::Isometry3;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::camera::Camera;
use crate::camera::formats::{CameraMeta, Provenance, format_camera};
use crate::geometry::rows_to_iso;
use crate::target::Target;
use board::{RayCache, board_truth};
use events::{SlideOptions, render_from_slide, slide_direction};

/// A rendered set of board views.
#[derive(Debug, Clone)]
pub struct BoardSetOptions {
    /// Views to render.
    pub count: usize,
    /// Seed of the random poses and noise.
    pub seed: u64,
    /// Largest off-axis angle of a board centre, degrees.
    pub max_off_axis_deg: f64,
    /// How each view is rendered.
    pub render: RenderOptions,
    /// Simulate event slides instead of plain frames.
    pub from_events: Option<SlideOptions>,
    /// Use these poses instead of random ones.
    pub poses: Option<Vec<Isometry3<f64>>>,
    /// Close-ups added after the random views ([`board::random_close_up_poses`], at least
    /// 20 corners showing); not with `poses`.
    pub close_ups: usize,
}

impl BoardSetOptions {
    /// The views' poses: `poses`, or `count` random ones and `close_ups` close-ups drawn
    /// from `rng`.
    fn choose_poses<R: rand::Rng>(
        &self,
        camera: &Camera,
        target: &Target,
        rng: &mut R,
    ) -> Result<Vec<Isometry3<f64>>> {
        if let Some(p) = &self.poses {
            return Ok(p.clone());
        }
        let mut poses = random_board_poses(camera, target, self.count, self.max_off_axis_deg, rng);
        if poses.len() < self.count.min(1) {
            bail!(
                "could not place any board view inside the image: the camera or target is unsuitable"
            );
        }
        let close = board::random_close_up_poses(camera, target, self.close_ups, 20, rng);
        if close.len() < self.close_ups {
            bail!(
                "could place only {} of {} close-ups with 20 or more corners in the image: the camera or target is unsuitable",
                close.len(),
                self.close_ups
            );
        }
        poses.extend(close);
        Ok(poses)
    }
}

/// The truth file written beside the frames (`truth.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BoardSetTruth {
    /// Camera file (hmdkit YAML) beside this one.
    pub camera: String,
    /// The target rendered.
    pub target: Target,
    /// `plain` or `events`.
    pub mode: String,
    /// How the views were rendered.
    pub render: RenderOptions,
    /// The slides, for event frames.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slide: Option<SlideOptions>,
    /// Every view's truth.
    pub views: Vec<BoardView>,
    /// Slide direction per view in the board frame (events mode).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub slide_directions: Vec<[f64; 2]>,
    /// The simulated recording, relative to this file (raw mode).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording: Option<String>,
    /// The sensor simulation (raw mode).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub raw: Option<raw::RawOptions>,
    /// When each slide happened; it ends at the pose of the view of the same index (raw mode).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub slides: Vec<raw::SlideTruth>,
}

/// Poses stored in a truth file.
pub fn poses_of_truth(t: &BoardSetTruth) -> Vec<Isometry3<f64>> {
    t.views
        .iter()
        .map(|v| rows_to_iso(&v.t_camera_from_board))
        .collect()
}

/// Render a set of board views into `out_dir` (frames, `camera.yaml`, `truth.json`).
pub fn write_board_set(
    camera: &Camera,
    target: &Target,
    opts: &BoardSetOptions,
    out_dir: &Path,
    quiet: bool,
) -> Result<BoardSetTruth> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.seed);
    let poses = opts.choose_poses(camera, target, &mut rng)?;
    let rays = RayCache::new(camera, opts.render.supersample);
    let slide_rays = opts.from_events.as_ref().map(|_| RayCache::new(camera, 2));
    let pb = crate::util::progress(poses.len() as u64, "rendering", quiet);
    let mut views = Vec::new();
    let mut dirs = Vec::new();
    for (k, pose) in poses.iter().enumerate() {
        let name = format!("frame_{k:04}.png");
        let img = match &opts.from_events {
            None => {
                render_board(
                    camera,
                    &rays,
                    target,
                    pose,
                    &opts.render,
                    &mut rng,
                    name.clone(),
                )?
                .0
            }
            Some(slide) => {
                let d = slide_direction(k, slide.one_direction);
                dirs.push(d);
                let sr = slide_rays.as_ref().expect("built for events mode");
                render_from_slide(sr, target, pose, d, slide, &opts.render, &mut rng)?
            }
        };
        crate::imageio::write_png(&out_dir.join(&name), &img)?;
        views.push(board_truth(camera, target, pose, name));
        pb.inc(1);
    }
    pb.finish_and_clear();
    let meta = CameraMeta {
        fit: None,
        provenance: Some(Provenance::hmdkit("hmdkit synth board (the true camera)")),
    };
    crate::util::write_atomic(
        &out_dir.join("camera.yaml"),
        format_camera(camera, &meta, crate::camera::formats::CameraFormat::Hmdkit)?.as_bytes(),
    )?;
    let truth = BoardSetTruth {
        camera: "camera.yaml".into(),
        target: target.clone(),
        mode: if opts.from_events.is_some() {
            "events"
        } else {
            "plain"
        }
        .into(),
        render: opts.render.clone(),
        slide: opts.from_events.clone(),
        views,
        slide_directions: dirs,
        recording: None,
        raw: None,
        slides: Vec::new(),
    };
    crate::util::write_atomic(
        &out_dir.join("truth.json"),
        serde_json::to_string_pretty(&truth)?.as_bytes(),
    )?;
    Ok(truth)
}

/// Simulate the raw event stream of a calibration session through the board views of `opts`
/// ([`raw::simulate_session`]) and write it to `recording` (`.aedat4` or `.h5`), with
/// `camera.yaml` and `truth.json` in `out_dir`.
pub fn write_raw_session(
    camera: &Camera,
    target: &Target,
    opts: &BoardSetOptions,
    raw_opts: &raw::RawOptions,
    recording: &Path,
    out_dir: &Path,
    quiet: bool,
) -> Result<(BoardSetTruth, u64)> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.seed);
    let poses = opts.choose_poses(camera, target, &mut rng)?;
    if poses.is_empty() {
        bail!(
            "could not place any board view inside the image: the camera or target is unsuitable"
        );
    }
    let pb = crate::util::progress(poses.len() as u64, "simulating", quiet);
    let (events, slides) = raw::simulate_session(
        camera,
        target,
        &poses,
        raw_opts,
        &opts.render,
        &mut rng,
        &pb,
    )?;
    pb.finish_and_clear();
    let sensor = crate::camera::CameraModel::image_size(camera);
    let written = crate::events::convert::convert_source(
        Box::new(crate::events::MemorySource::new(events, Some(sensor))),
        recording,
        sensor,
        None,
    )?
    .written;
    let meta = CameraMeta {
        fit: None,
        provenance: Some(Provenance::hmdkit(
            "hmdkit synth board --raw (the true camera)",
        )),
    };
    crate::util::write_atomic(
        &out_dir.join("camera.yaml"),
        format_camera(camera, &meta, crate::camera::formats::CameraFormat::Hmdkit)?.as_bytes(),
    )?;
    let views = poses
        .iter()
        .enumerate()
        .map(|(k, p)| board_truth(camera, target, p, format!("slide_{k:04}")))
        .collect();
    let rel = pathdiff(recording, out_dir);
    let truth = BoardSetTruth {
        camera: "camera.yaml".into(),
        target: target.clone(),
        mode: "raw".into(),
        render: opts.render.clone(),
        slide: None,
        views,
        slide_directions: slides.iter().map(|s| s.direction).collect(),
        recording: Some(rel),
        raw: Some(raw_opts.clone()),
        slides,
    };
    crate::util::write_atomic(
        &out_dir.join("truth.json"),
        serde_json::to_string_pretty(&truth)?.as_bytes(),
    )?;
    Ok((truth, written))
}

/// `path` relative to `dir` when it lies inside it, else as given.
fn pathdiff(path: &Path, dir: &Path) -> String {
    path.strip_prefix(dir)
        .unwrap_or(path)
        .to_string_lossy()
        .into_owned()
}
