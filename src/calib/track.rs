//! Head-board tracking in a calibrated multi-camera rig: one multi-view PnP per frame
//! (`T_world_from_board` minimising reprojection over every view that sees the board),
//! outlier views rejected, frames with too few views flagged, short gaps interpolated.

use std::sync::Arc;

use anyhow::{Result, bail};
use nalgebra::{DVector, Isometry3, Point2, Point3};
use serde::Serialize;

use super::intrinsics::{pose_vec, vec_pose};
use super::model::{self, DiffCamera};
use super::pnp::board_pose_estimate;
use crate::camera::Camera;
use crate::camera::easymocap::RigCamera;
use crate::solve::{Factor, Problem};

/// Settings of the tracker.
#[derive(Debug, Clone, Serialize)]
pub struct TrackOptions {
    /// Frames seen by fewer views are flagged (no pose).
    pub min_views: usize,
    /// A view is an outlier when its RMS exceeds `max(outlier_min_px, 4 × median view RMS)`.
    pub outlier_min_px: f64,
    /// Gaps of at most this many frames are interpolated (SLERP + linear).
    pub max_gap: usize,
}

impl Default for TrackOptions {
    fn default() -> Self {
        Self {
            min_views: 2,
            outlier_min_px: 2.0,
            max_gap: 5,
        }
    }
}

/// One solved (or flagged) frame.
#[derive(Debug, Clone, Serialize)]
pub struct TrackedFrame {
    pub frame: usize,
    /// `T_world_from_board`; `None` when the frame could not be solved.
    #[serde(skip)]
    pub t_world_from_board: Option<Isometry3<f64>>,
    /// Names of the views used.
    pub views: Vec<String>,
    /// RMS reprojection error over the used views, pixels.
    pub residual_px: f64,
    /// `solved`, `interpolated`, `too_few_views` or `failed: <why>`.
    pub status: String,
}

struct RigFactor {
    cam: Arc<DiffCamera>,
    t_camera_from_world: [f64; 6],
    board: [f64; 3],
    observed: [f64; 2],
}

impl<T: nalgebra::RealField> Factor<T> for RigFactor {
    fn residual_func(&self, params: &[DVector<T>]) -> DVector<T> {
        // board -> world (the unknown), then world -> camera (fixed).
        let pw = model::transform(&params[0], self.board);
        let cw = DVector::from_iterator(
            6,
            self.t_camera_from_world
                .iter()
                .map(|x| T::from_f64(*x).expect("f64")),
        );
        let w = [cw[0].clone(), cw[1].clone(), cw[2].clone()];
        let mut pc = model::rotate(w, pw);
        for (i, p) in pc.iter_mut().enumerate() {
            *p += cw[3 + i].clone();
        }
        model::pixel_residual(self.cam.project(&pc), self.observed)
    }
}

fn view_rms(problem: &Problem, counts: &[usize]) -> Vec<f64> {
    let r = problem.residuals();
    let mut out = Vec::new();
    let mut at = 0;
    for &n in counts {
        let s: f64 = r[at..at + 2 * n].iter().map(|x| x * x).sum();
        out.push((s / n as f64).sqrt());
        at += 2 * n;
    }
    out
}

/// Multi-view pose of the board for one frame. `obs`: (camera index, corners in target order).
pub fn solve_frame(
    rig: &[RigCamera],
    cams: &[Arc<DiffCamera>],
    board: &[Point3<f64>],
    obs: &[(usize, Vec<Point2<f64>>)],
    opts: &TrackOptions,
) -> Result<(Isometry3<f64>, Vec<usize>, f64)> {
    if obs.len() < opts.min_views {
        bail!("seen by {} view(s), needs {}", obs.len(), opts.min_views);
    }
    // Start from the single-view pose in the view with the most spread corners.
    let spread = |c: &[Point2<f64>]| c.iter().map(|p| (p - c[0]).norm()).fold(0.0, f64::max);
    let (best_i, _) = obs
        .iter()
        .enumerate()
        .max_by(|a, b| spread(&a.1.1).total_cmp(&spread(&b.1.1)))
        .expect("not empty");
    let (ci, corners) = &obs[best_i];
    let single = board_pose_estimate(&Camera::Pinhole(rig[*ci].camera.clone()), board, corners)?;
    let mut pose = rig[*ci].t_camera_from_world.inverse() * single;
    let mut used: Vec<usize> = (0..obs.len()).collect();
    for _ in 0..3 {
        let mut problem = Problem::new();
        problem.add_parameter("pose", pose_vec(&pose));
        let mut counts = Vec::new();
        for &k in &used {
            let (ci, corners) = &obs[k];
            let cw = pose_vec(&rig[*ci].t_camera_from_world);
            for (q, o) in board.iter().zip(corners) {
                let f = RigFactor {
                    cam: cams[*ci].clone(),
                    t_camera_from_world: std::array::from_fn(|i| cw[i]),
                    board: [q.x, q.y, q.z],
                    observed: [o.x, o.y],
                };
                problem.add_residual(2, &["pose"], Box::new(f), Some(3.0));
            }
            counts.push(corners.len());
        }
        problem.solve(30)?;
        pose = vec_pose(&problem.values["pose"]);
        let rms = view_rms(&problem, &counts);
        let thr = (4.0 * crate::util::median(&rms)).max(opts.outlier_min_px);
        let keep: Vec<usize> = used
            .iter()
            .zip(&rms)
            .filter(|(_, r)| **r <= thr)
            .map(|(k, _)| *k)
            .collect();
        if keep.len() == used.len() || keep.len() < opts.min_views {
            let total = (rms
                .iter()
                .zip(&counts)
                .map(|(r, n)| r * r * *n as f64)
                .sum::<f64>()
                / counts.iter().sum::<usize>() as f64)
                .sqrt();
            return Ok((pose, used.iter().map(|k| obs[*k].0).collect(), total));
        }
        used = keep;
    }
    bail!("views kept disagreeing after outlier rejection")
}

/// Fill gaps of at most `max_gap` frames between solved frames by SLERP + linear interpolation.
pub fn interpolate_gaps(frames: &mut [TrackedFrame], max_gap: usize) {
    let solved: Vec<usize> = (0..frames.len())
        .filter(|&i| frames[i].t_world_from_board.is_some())
        .collect();
    for w in solved.windows(2) {
        let (a, b) = (w[0], w[1]);
        let gap = b - a - 1;
        if gap == 0 || gap > max_gap {
            continue;
        }
        let (pa, pb) = (
            frames[a].t_world_from_board.unwrap(),
            frames[b].t_world_from_board.unwrap(),
        );
        for (j, f) in frames[a + 1..b].iter_mut().enumerate() {
            let s = (j + 1) as f64 / (b - a) as f64;
            f.t_world_from_board = Some(pa.lerp_slerp(&pb, s));
            f.status = "interpolated".into();
        }
    }
}
