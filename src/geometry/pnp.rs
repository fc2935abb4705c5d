//! Board pose from one view (PnP) for any central camera, including corners beyond 90 deg
//! off-axis where pinhole-style solvers cannot work: corners are lifted to unit bearings, a
//! linear solve on the bearings gives two candidates (the planar ambiguity), both are refined
//! on pixel error by the shared least-squares core, and the better one is kept.

use anyhow::{Result, bail, ensure};
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Point2, Point3, Translation3, UnitQuaternion, Vector3,
};
use serde::Serialize;

use crate::camera::diff::{self as model, DiffCamera};
use crate::camera::{Camera, CameraModel};
use crate::geometry::nearest_rotation;
use crate::geometry::{pose_vec, vec_pose};
use crate::solve::{Factor, Problem};

/// A board pose with its uncertainty.
#[derive(Debug, Clone, Serialize)]
pub struct BoardPose {
    /// `T_camera_from_board` (metres).
    #[serde(skip)]
    pub t_camera_from_board: Isometry3<f64>,
    /// Euclidean reprojection error of each corner, pixels.
    pub residuals_px: Vec<f64>,
    /// RMS of `residuals_px`.
    pub rms_px: f64,
    /// 1-sigma of the rotation vector (deg) and of the translation (mm).
    pub std_rotation_deg: [f64; 3],
    /// 1-sigma of the translation, millimetres.
    pub std_translation_mm: [f64; 3],
}

struct PoseFactor {
    cam: std::sync::Arc<DiffCamera>,
    board: [f64; 3],
    observed: [f64; 2],
}

impl<T: nalgebra::RealField> Factor<T> for PoseFactor {
    fn residual_func(&self, params: &[DVector<T>]) -> DVector<T> {
        let p = model::transform(&params[0], self.board);
        model::pixel_residual(self.cam.project(&p), self.observed)
    }
}

/// Linear pose from bearings of planar points (`z = 0`): `b × [r1 r2 t] (X, Y, 1) = 0`.
pub(crate) fn linear_from_bearings(
    board: &[Point3<f64>],
    bearings: &[Vector3<f64>],
) -> Option<Isometry3<f64>> {
    let n = board.len();
    let (mx, my) = (
        board.iter().map(|p| p.x).sum::<f64>() / n as f64,
        board.iter().map(|p| p.y).sum::<f64>() / n as f64,
    );
    let s = board
        .iter()
        .map(|p| (p.x - mx).hypot(p.y - my))
        .sum::<f64>()
        / n as f64;
    if s <= 0.0 {
        return None;
    }
    let mut a = DMatrix::<f64>::zeros(3 * n, 9);
    for (i, (p, b)) in board.iter().zip(bearings).enumerate() {
        let x = [(p.x - mx) / s, (p.y - my) / s, 1.0];
        for k in 0..3 {
            // Row 0: -b_z (h2 . x) + b_y (h3 . x); row 1: b_z (h1 . x) - b_x (h3 . x); row 2: -b_y (h1 . x) + b_x (h2 . x).
            a[(3 * i, 3 + k)] = -b.z * x[k];
            a[(3 * i, 6 + k)] = b.y * x[k];
            a[(3 * i + 1, k)] = b.z * x[k];
            a[(3 * i + 1, 6 + k)] = -b.x * x[k];
            a[(3 * i + 2, k)] = -b.y * x[k];
            a[(3 * i + 2, 3 + k)] = b.x * x[k];
        }
    }
    let svd = a.svd(false, true);
    let (imin, _) = svd.singular_values.argmin();
    let h = svd.v_t?.row(imin).transpose();
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    // Undo the normalisation: x' = N x.
    let norm = Matrix3::new(1.0 / s, 0.0, -mx / s, 0.0, 1.0 / s, -my / s, 0.0, 0.0, 1.0);
    let mut hm = hn * norm;
    // Cheirality: points lie along their bearings, not opposite.
    let front: f64 = board
        .iter()
        .zip(bearings)
        .map(|(p, b)| b.dot(&(hm * Vector3::new(p.x, p.y, 1.0))))
        .sum();
    if front < 0.0 {
        hm = -hm;
    }
    let lam = 2.0 / (hm.column(0).norm() + hm.column(1).norm());
    let r1 = hm.column(0) * lam;
    let r2 = hm.column(1) * lam;
    let t = hm.column(2) * lam;
    let m = Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]);
    let rot = UnitQuaternion::from_rotation_matrix(&nearest_rotation(&m)?);
    Some(Isometry3::from_parts(
        Translation3::from(t.into_owned()),
        rot,
    ))
}

/// The other pose of the planar ambiguity: the board normal mirrored about the line of sight
/// to the board centre, the centre kept.
pub(crate) fn mirrored(t: &Isometry3<f64>, centre_board: &Point3<f64>) -> Isometry3<f64> {
    let c = t * centre_board;
    let v = c.coords.normalize();
    let n = t.rotation * Vector3::z();
    let n2 = v * (2.0 * n.dot(&v)) - n;
    let turn = UnitQuaternion::rotation_between(&n, &n2).unwrap_or_else(UnitQuaternion::identity);
    let rot = turn * t.rotation;
    Isometry3::from_parts(
        Translation3::from(c.coords - rot * centre_board.coords),
        rot,
    )
}

/// Refine a pose on pixel error; returns the pose, its cost and the problem (for statistics).
fn refine(
    cam: &std::sync::Arc<DiffCamera>,
    board: &[Point3<f64>],
    corners: &[Point2<f64>],
    init: &Isometry3<f64>,
) -> Result<(Problem, f64)> {
    let mut problem = Problem::new();
    problem.add_parameter("pose", pose_vec(init));
    for (q, o) in board.iter().zip(corners) {
        let f = PoseFactor {
            cam: cam.clone(),
            board: [q.x, q.y, q.z],
            observed: [o.x, o.y],
        };
        problem.add_residual(2, &["pose"], Box::new(f), None);
    }
    let rep = problem.solve(50)?;
    Ok((problem, rep.final_cost))
}

/// The refined pose problem of a planar board (corners in target order) seen by `camera`:
/// both candidates of the planar ambiguity refined, the one with the lower cost kept.
fn solve_pose(camera: &Camera, board: &[Point3<f64>], corners: &[Point2<f64>]) -> Result<Problem> {
    ensure!(
        board.len() == corners.len(),
        "{} corners for a board of {}",
        corners.len(),
        board.len()
    );
    ensure!(board.len() >= 4, "a pose needs at least 4 corners");
    if corners.iter().any(|p| !p.x.is_finite() || !p.y.is_finite()) {
        bail!("corner pixels contain a non-finite number");
    }
    let mut bearings = Vec::with_capacity(corners.len());
    for p in corners {
        match camera.unproject(p) {
            Some(b) => bearings.push(b),
            None => bail!(
                "corner ({:.1}, {:.1}) lies outside the camera model's domain",
                p.x,
                p.y
            ),
        }
    }
    let Some(lin) = linear_from_bearings(board, &bearings) else {
        bail!("the linear pose solve failed (degenerate corner layout)");
    };
    let centre =
        Point3::from(board.iter().map(|p| p.coords).sum::<Vector3<f64>>() / board.len() as f64);
    let cam = std::sync::Arc::new(DiffCamera::of(camera));
    let mut best: Option<(Problem, f64)> = None;
    for init in [lin, mirrored(&lin, &centre)] {
        let (p, cost) = refine(&cam, board, corners, &init)?;
        if best.as_ref().is_none_or(|b| cost < b.1) {
            best = Some((p, cost));
        }
    }
    Ok(best.expect("two candidates tried").0)
}

/// `T_camera_from_board` alone, without the statistics of [`board_pose`] (for hot loops).
pub fn board_pose_estimate(
    camera: &Camera,
    board: &[Point3<f64>],
    corners: &[Point2<f64>],
) -> Result<Isometry3<f64>> {
    Ok(vec_pose(
        &solve_pose(camera, board, corners)?.values["pose"],
    ))
}

/// Per-corner pixel errors of a solved pose problem, and their RMS.
fn pixel_errors(problem: &Problem) -> (Vec<f64>, f64) {
    let r = problem.residuals();
    let e: Vec<f64> = r.chunks(2).map(|c| c[0].hypot(c[1])).collect();
    let rms = (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
    (e, rms)
}

/// `T_camera_from_board` and the RMS of its pixel errors, without the standard deviations of
/// [`board_pose`]: how well one pose through `camera` explains the corners.
pub fn board_pose_rms_px(
    camera: &Camera,
    board: &[Point3<f64>],
    corners: &[Point2<f64>],
) -> Result<(Isometry3<f64>, f64)> {
    let problem = solve_pose(camera, board, corners)?;
    Ok((vec_pose(&problem.values["pose"]), pixel_errors(&problem).1))
}

/// Pose of a planar board (corners in target order) seen by `camera`, with per-corner
/// residuals and standard deviations.
pub fn board_pose(
    camera: &Camera,
    board: &[Point3<f64>],
    corners: &[Point2<f64>],
) -> Result<BoardPose> {
    let problem = solve_pose(camera, board, corners)?;
    let pose = vec_pose(&problem.values["pose"]);
    let (residuals_px, rms_px) = pixel_errors(&problem);
    let sd = problem.standard_deviations()?;
    let s = &sd["pose"];
    let g = |i: usize| s[i].unwrap_or(f64::NAN);
    Ok(BoardPose {
        t_camera_from_board: pose,
        residuals_px,
        rms_px,
        std_rotation_deg: [g(0).to_degrees(), g(1).to_degrees(), g(2).to_degrees()],
        std_translation_mm: [g(3) * 1e3, g(4) * 1e3, g(5) * 1e3],
    })
}
