//! Head-board tracking in a calibrated multi-camera rig: one multi-view PnP per frame
//! (`T_world_from_board` minimising reprojection over every view that sees the board),
//! outlier views rejected, frames with too few views flagged, short gaps interpolated.

use std::sync::Arc;

use anyhow::{Result, bail};
use nalgebra::{
    DVector, Isometry3, Matrix2, Matrix2x3, Matrix2x6, Matrix6, Point2, Point3, Translation3,
    UnitQuaternion, Vector2, Vector3, Vector6,
};
use serde::Serialize;

use crate::camera::diff::{self as model, DiffCamera};
use crate::camera::easymocap::RigCamera;
use crate::camera::pinhole::Pinhole;
use crate::camera::{Camera, CameraModel};
use crate::geometry::pnp::{board_pose_estimate, linear_from_bearings, mirrored};
use crate::geometry::{pose_vec, vec_pose};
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
    /// The frame's index in the capture.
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

/// One view of the board: camera, `T_camera_from_world`, corners in target order.
type View<'a> = (&'a Pinhole, &'a Isometry3<f64>, &'a [Point2<f64>]);

/// Per-view RMS after a refinement, and the pose.
type Refined = (Isometry3<f64>, Vec<f64>);

/// Multi-view pose of the board for one frame. `obs`: (camera index, corners in target order).
/// Returns `T_world_from_board`, the camera indices used and the RMS reprojection error (px).
///
/// The fast path: a linear start in the view with the most spread corners (both candidates of
/// the planar ambiguity), then a Gauss-Newton / Levenberg-Marquardt refinement of the 6-DoF pose
/// over every view with analytic Jacobians of the pinhole + distortion model and Huber weights.
/// [`solve_frame_lm`] solves the same problem with the shared least-squares core.
pub fn solve_frame(
    rig: &[RigCamera],
    board: &[Point3<f64>],
    obs: &[(usize, Vec<Point2<f64>>)],
    opts: &TrackOptions,
) -> Result<(Isometry3<f64>, Vec<usize>, f64)> {
    let start = start_pose(rig, board, obs, opts)?;
    reject_outliers(obs, opts, start, |used, pose| {
        let views: Vec<View> = used
            .iter()
            .map(|&k| {
                let (ci, c) = &obs[k];
                (
                    &rig[*ci].camera,
                    &rig[*ci].t_camera_from_world,
                    c.as_slice(),
                )
            })
            .collect();
        Ok(refine_rig_pose(&views, board, pose, 30))
    })
}

/// [`solve_frame`] on the shared least-squares core (automatic differentiation); the
/// reference the fast path is checked and benchmarked against.
pub fn solve_frame_lm(
    rig: &[RigCamera],
    cams: &[Arc<DiffCamera>],
    board: &[Point3<f64>],
    obs: &[(usize, Vec<Point2<f64>>)],
    opts: &TrackOptions,
) -> Result<(Isometry3<f64>, Vec<usize>, f64)> {
    if obs.len() < opts.min_views {
        bail!("seen by {} view(s), needs {}", obs.len(), opts.min_views);
    }
    let (ci, corners) = &obs[most_spread(obs)];
    let single = board_pose_estimate(&Camera::Pinhole(rig[*ci].camera.clone()), board, corners)?;
    let start = rig[*ci].t_camera_from_world.inverse() * single;
    reject_outliers(obs, opts, start, |used, pose| {
        let mut problem = Problem::new();
        problem.add_parameter("pose", pose_vec(&pose));
        let mut counts = Vec::new();
        for &k in used {
            let (ci, corners) = &obs[k];
            let cw = pose_vec(&rig[*ci].t_camera_from_world);
            for (q, o) in board.iter().zip(corners) {
                let f = RigFactor {
                    cam: cams[*ci].clone(),
                    t_camera_from_world: std::array::from_fn(|i| cw[i]),
                    board: [q.x, q.y, q.z],
                    observed: [o.x, o.y],
                };
                problem.add_residual(2, &["pose"], Box::new(f), Some(HUBER_PX));
            }
            counts.push(corners.len());
        }
        problem.solve(30)?;
        Ok((
            vec_pose(&problem.values["pose"]),
            view_rms(&problem, &counts),
        ))
    })
}

/// Huber threshold of the multi-view refinement, pixels.
const HUBER_PX: f64 = 3.0;

/// Index of the observation whose corners spread the most in the image.
fn most_spread(obs: &[(usize, Vec<Point2<f64>>)]) -> usize {
    let spread = |c: &[Point2<f64>]| c.iter().map(|p| (p - c[0]).norm()).fold(0.0, f64::max);
    obs.iter()
        .enumerate()
        .max_by(|a, b| spread(&a.1.1).total_cmp(&spread(&b.1.1)))
        .map(|(i, _)| i)
        .expect("not empty")
}

/// `T_world_from_board` to start from: the linear single-view pose in the most spread view,
/// both planar candidates refined in that view, the better one kept.
fn start_pose(
    rig: &[RigCamera],
    board: &[Point3<f64>],
    obs: &[(usize, Vec<Point2<f64>>)],
    opts: &TrackOptions,
) -> Result<Isometry3<f64>> {
    if obs.len() < opts.min_views {
        bail!("seen by {} view(s), needs {}", obs.len(), opts.min_views);
    }
    let (ci, corners) = &obs[most_spread(obs)];
    let r = &rig[*ci];
    if corners.len() != board.len() || board.len() < 4 {
        bail!(
            "{} corners for a board of {} in camera {}",
            corners.len(),
            board.len(),
            r.name
        );
    }
    let bearings: Option<Vec<_>> = corners.iter().map(|p| r.camera.unproject(p)).collect();
    let Some(bearings) = bearings else {
        bail!("a corner lies outside camera {}'s model domain", r.name);
    };
    let Some(lin) = linear_from_bearings(board, &bearings) else {
        bail!("the linear pose solve failed in camera {}", r.name);
    };
    let world_from_camera = r.t_camera_from_world.inverse();
    let centre =
        Point3::from(board.iter().map(|p| p.coords).sum::<Vector3<f64>>() / board.len() as f64);
    let view = [(&r.camera, &r.t_camera_from_world, corners.as_slice())];
    let best = [lin, mirrored(&lin, &centre)]
        .into_iter()
        .map(|c| refine_rig_pose(&view, board, world_from_camera * c, 15))
        .min_by(|a, b| a.1[0].total_cmp(&b.1[0]))
        .expect("two candidates");
    Ok(best.0)
}

/// Refine with `refine(used views, start)`, drop views whose RMS exceeds
/// `max(outlier_min_px, 4 × median)`, and repeat (at most three rounds).
fn reject_outliers(
    obs: &[(usize, Vec<Point2<f64>>)],
    opts: &TrackOptions,
    start: Isometry3<f64>,
    mut refine: impl FnMut(&[usize], Isometry3<f64>) -> Result<Refined>,
) -> Result<(Isometry3<f64>, Vec<usize>, f64)> {
    let mut pose = start;
    let mut used: Vec<usize> = (0..obs.len()).collect();
    for _ in 0..3 {
        let (p, rms) = refine(&used, pose)?;
        pose = p;
        let thr = (4.0 * crate::util::median(&rms)).max(opts.outlier_min_px);
        let keep: Vec<usize> = used
            .iter()
            .zip(&rms)
            .filter(|(_, r)| **r <= thr)
            .map(|(k, _)| *k)
            .collect();
        if keep.len() == used.len() || keep.len() < opts.min_views {
            let counts: Vec<usize> = used.iter().map(|k| obs[*k].1.len()).collect();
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

/// Pixel of a camera-frame point and its 2x3 Jacobian, pinhole with OpenCV distortion.
fn project_jacobian(cam: &Pinhole, p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
    if p.z <= 1e-9 {
        return None;
    }
    let iz = 1.0 / p.z;
    let (x, y) = (p.x * iz, p.y * iz);
    let (xd, d) = cam.distort_with_jacobian(Vector2::new(x, y));
    // d(x, y) / d(p).
    let n = Matrix2x3::new(iz, 0.0, -x * iz, 0.0, iz, -y * iz);
    let f = Matrix2::new(cam.focal[0], 0.0, 0.0, cam.focal[1]);
    let px = Vector2::new(
        cam.focal[0] * xd.x + cam.principal[0],
        cam.focal[1] * xd.y + cam.principal[1],
    );
    Some((px, f * d * n))
}

/// Levenberg-Marquardt on `T_world_from_board` over `views` (camera, `T_camera_from_world`,
/// corners): left-multiplied updates `exp(δ)`, analytic Jacobians, Huber weights. Returns the
/// pose and the RMS of each view.
fn refine_rig_pose(
    views: &[View],
    board: &[Point3<f64>],
    start: Isometry3<f64>,
    max_iterations: usize,
) -> Refined {
    // Corners taken part in the fit, per view.
    let mut keep: Vec<Vec<bool>> = views.iter().map(|v| vec![true; v.2.len()]).collect();
    let mut pose = lm_pose(views, board, start, max_iterations, &keep);
    // Corners far off the fit (a detector slip) leave it, and the fit runs once more.
    let errors = corner_errors(views, board, &pose);
    let all: Vec<f64> = errors.iter().flatten().copied().collect();
    let limit = (CORNER_OUTLIER_MEDIANS * crate::util::median(&all)).max(HUBER_PX);
    let mut dropped = false;
    for (k, e) in keep.iter_mut().zip(&errors) {
        for (k, e) in k.iter_mut().zip(e) {
            if *e > limit {
                *k = false;
                dropped = true;
            }
        }
    }
    if dropped {
        pose = lm_pose(views, board, pose, max_iterations, &keep);
    }
    let rms = corner_errors(views, board, &pose)
        .iter()
        .zip(&keep)
        .map(|(e, k)| {
            let used: Vec<f64> = e
                .iter()
                .zip(k)
                .filter(|(_, k)| **k)
                .map(|(e, _)| *e)
                .collect();
            // A view that lost more than a fifth of its corners is not trusted at all.
            if used.len() * 5 < e.len() * 4 {
                return f64::INFINITY;
            }
            (used.iter().map(|e| e * e).sum::<f64>() / used.len() as f64).sqrt()
        })
        .collect();
    (pose, rms)
}

/// A corner whose error exceeds this many times the median corner error (and the Huber
/// threshold) is left out of the multi-view fit.
const CORNER_OUTLIER_MEDIANS: f64 = 5.0;

/// Reprojection error of every corner of every view, pixels (infinite behind a camera).
fn corner_errors(views: &[View], board: &[Point3<f64>], pose: &Isometry3<f64>) -> Vec<Vec<f64>> {
    views
        .iter()
        .map(|(cam, cw, corners)| {
            board
                .iter()
                .zip(corners.iter())
                .map(|(q, o)| {
                    cam.project(&(*cw * (pose * q)).coords)
                        .map_or(f64::INFINITY, |p| (p - o).norm())
                })
                .collect()
        })
        .collect()
}

/// The Levenberg-Marquardt loop of [`refine_rig_pose`] over the corners marked in `keep`.
fn lm_pose(
    views: &[View],
    board: &[Point3<f64>],
    start: Isometry3<f64>,
    max_iterations: usize,
    keep: &[Vec<bool>],
) -> Isometry3<f64> {
    // Robust cost, normal equations at `pose`; `None` for the Jacobians gives the cost alone.
    let evaluate = |pose: &Isometry3<f64>,
                    normal: Option<(&mut Matrix6<f64>, &mut Vector6<f64>)>| {
        let mut cost = 0.0;
        let mut acc = normal;
        for ((cam, cw, corners), keep) in views.iter().zip(keep) {
            let rot_cw = cw.rotation.to_rotation_matrix();
            for ((q, o), _) in board.iter().zip(corners.iter()).zip(keep).filter(|x| *x.1) {
                let pw = pose * q;
                let pc = **cw * pw;
                let Some((px, j)) = project_jacobian(cam, &pc.coords) else {
                    cost += HUBER_PX * HUBER_PX * 50.0;
                    continue;
                };
                let r = px - o.coords;
                let e = r.norm();
                let (rho, w) = if e <= HUBER_PX {
                    (e * e, 1.0)
                } else {
                    (2.0 * HUBER_PX * e - HUBER_PX * HUBER_PX, HUBER_PX / e)
                };
                cost += rho;
                if let Some((h, g)) = acc.as_mut() {
                    // d pc / d(ω, v) = R_cw [-[pw]x | I].
                    let jr = j * rot_cw.matrix();
                    let mut jp = Matrix2x6::zeros();
                    jp.fixed_view_mut::<2, 3>(0, 0)
                        .copy_from(&(jr * -pw.coords.cross_matrix()));
                    jp.fixed_view_mut::<2, 3>(0, 3).copy_from(&jr);
                    **h += jp.transpose() * jp * w;
                    **g += jp.transpose() * r * w;
                }
            }
        }
        cost
    };
    let mut pose = start;
    let mut lambda = 1e-3;
    for _ in 0..max_iterations {
        let mut h = Matrix6::zeros();
        let mut g = Vector6::zeros();
        let cost = evaluate(&pose, Some((&mut h, &mut g)));
        let mut improved = false;
        for _ in 0..10 {
            let mut hd = h;
            for i in 0..6 {
                hd[(i, i)] *= 1.0 + lambda;
            }
            let Some(step) = hd.cholesky().map(|c| c.solve(&-g)) else {
                lambda *= 10.0;
                continue;
            };
            let turn = UnitQuaternion::from_scaled_axis(step.fixed_rows::<3>(0).into_owned());
            let next = Isometry3::from_parts(
                Translation3::from(step.fixed_rows::<3>(3).into_owned()),
                turn,
            ) * pose;
            if evaluate(&next, None) <= cost {
                pose = next;
                lambda = (lambda * 0.1).max(1e-9);
                improved = step.norm() > 1e-12;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    pose
}

/// Solve every frame of a capture (in parallel) and interpolate short gaps. `observations[k]`
/// holds frame `k`'s views.
pub fn track_frames(
    rig: &[RigCamera],
    board: &[Point3<f64>],
    observations: &[Vec<crate::extrinsics::capture::Observation>],
    opts: &TrackOptions,
) -> Vec<TrackedFrame> {
    use rayon::prelude::*;
    let mut frames: Vec<TrackedFrame> = observations
        .par_iter()
        .enumerate()
        .map(|(fi, obs)| match solve_frame(rig, board, obs, opts) {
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
        })
        .collect();
    interpolate_gaps(&mut frames, opts.max_gap);
    frames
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
