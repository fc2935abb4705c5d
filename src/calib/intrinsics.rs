//! Scaramuzza intrinsics from checkerboard views: linear initialisation (Scaramuzza 2006)
//! with every sign candidate pruned, a centre search, then one joint robust refinement of
//! centre, stretch, polynomial and all board poses, with outlier rejection.

use anyhow::{Result, bail, ensure};
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion,
    Vector3,
};
use rayon::prelude::*;
use serde::Serialize;

use crate::camera::Scaramuzza;
use crate::camera::diff::{self as model, POLY_SCALE, POLY_START};
use crate::geometry::nearest_rotation;
use crate::geometry::{pose_vec, vec_pose};
use crate::solve::{Factor, Problem};
use crate::util::median;

/// Below this largest board tilt (degrees) a view set is taken as all fronto-parallel.
pub const FRONTO_PARALLEL_DEG: f64 = 12.0;

/// Observed corners of one view, in the target's canonical order.
#[derive(Debug, Clone)]
pub struct View {
    /// The view's name (its image or moment).
    pub name: String,
    /// Observed corners, pixels (column, row; 0-based).
    pub corners_px: Vec<Point2<f64>>,
    /// The board points of `corners_px` where they are not the whole target's (a part of the
    /// board, [`crate::target::part::detect_board_or_part`]), metres.
    pub board_m: Option<Vec<Point3<f64>>>,
}

impl View {
    /// A view of the whole board.
    pub fn whole(name: String, corners_px: Vec<Point2<f64>>) -> Self {
        Self {
            name,
            corners_px,
            board_m: None,
        }
    }

    /// The board point of each corner: `board_m`, or the whole target's `whole`.
    pub fn board<'a>(&'a self, whole: &'a [Point3<f64>]) -> &'a [Point3<f64>] {
        self.board_m.as_deref().unwrap_or(whole)
    }

    /// Each corner as `[u - cx, v - cy, X, Y]`: pixel about `centre`, board point (z = 0).
    fn centred(&self, whole: &[Point3<f64>], centre: [f64; 2]) -> Vec<[f64; 4]> {
        self.corners_px
            .iter()
            .zip(self.board(whole))
            .map(|(p, q)| [p.x - centre[0], p.y - centre[1], q.x, q.y])
            .collect()
    }
}

/// Settings of the intrinsic calibration.
#[derive(Debug, Clone, Serialize)]
pub struct IntrinsicsOptions {
    /// Degree of `f(ρ)` (≥ 2).
    pub degree: usize,
    /// Keep the stretch at the identity.
    pub fix_stretch: bool,
    /// Huber scale of the robust loss, pixels.
    pub huber_px: f64,
    /// A corner is an outlier above `max(outlier_min_px, outlier_sigmas × σ)`.
    pub outlier_sigmas: f64,
    /// The smallest outlier threshold, pixels.
    pub outlier_min_px: f64,
    /// A view is rejected when more than this fraction of its corners are outliers.
    pub view_outlier_fraction: f64,
    /// Iteration limit of each refinement.
    pub max_iterations: usize,
    /// Resamples of the bootstrap over views ([`super::bootstrap`]) that the calibration
    /// commands run after the fit; 0: none.
    pub bootstrap_resamples: usize,
    /// Where no detector finds the whole board in an image, use the largest part of it that
    /// shows (close-ups, boards past the image or the lens's field), which reaches the edge of
    /// the field of view whole boards leave out.
    pub board_parts: bool,
    /// The images are frames reconstructed from events of a board slid in front of the
    /// camera (E2VID and the like), whose edges trail along the slide: fit each corner with
    /// the trail on a patch resampled in the board's frame
    /// ([`crate::target::board_frame::refine_with_trail`]).
    pub trail_fit: bool,
    /// Where no board was found on an image or a moment's image, look again on pinhole views of
    /// its textured regions through a first calibration from the views that were found
    /// ([`super::second_look`]), then calibrate on all. `hmdkit intrinsics` sets it for
    /// images and leaves it off with the trail fit and for recordings (docs/intrinsics.md
    /// says why).
    pub second_look: bool,
}

impl Default for IntrinsicsOptions {
    fn default() -> Self {
        Self {
            degree: 4,
            fix_stretch: false,
            huber_px: 1.0,
            outlier_sigmas: 6.0,
            outlier_min_px: 1.0,
            view_outlier_fraction: 0.25,
            max_iterations: 60,
            bootstrap_resamples: 30,
            board_parts: true,
            trail_fit: false,
            second_look: true,
        }
    }
}

/// Reprojection figures of one view.
#[derive(Debug, Clone, Serialize)]
pub struct ViewReport {
    /// The view's name.
    pub name: String,
    /// Whether the view took part in the final solve.
    pub used: bool,
    /// Corners kept (not outliers).
    pub inlier_corners: usize,
    /// Mean and RMS Euclidean reprojection error over the kept corners, and the largest.
    pub mean_error_px: f64,
    /// RMS reprojection error over the kept corners, pixels.
    pub rms_error_px: f64,
    /// Largest reprojection error over the kept corners, pixels.
    pub max_error_px: f64,
    /// Indices (target order) of the corners rejected as outliers.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub rejected_corners: Vec<usize>,
    /// Why the view was rejected, if it was.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rejected_because: Option<String>,
}

/// Standard deviations of the intrinsic parameters.
#[derive(Debug, Clone, Serialize)]
pub struct IntrinsicsStd {
    /// Of the principal point `(u, v)`, pixels.
    pub centre: [f64; 2],
    /// Of the stretch `(c, d, e)`; `None` where it is fixed.
    pub stretch: [Option<f64>; 3],
    /// Of `[a0, a2, a3, …]`.
    pub poly: Vec<f64>,
}

/// Result of an intrinsic calibration.
#[derive(Debug, Clone)]
pub struct Intrinsics {
    /// The calibrated model.
    pub camera: Scaramuzza,
    /// `T_camera_from_board` of each view (identity for rejected ones).
    pub poses: Vec<Isometry3<f64>>,
    /// Per-view figures, in input order.
    pub views: Vec<ViewReport>,
    /// Mean / RMS / max Euclidean reprojection error over the kept corners of the used views.
    pub mean_error_px: f64,
    /// RMS reprojection error over the kept corners, pixels.
    pub rms_error_px: f64,
    /// Largest reprojection error over the kept corners, pixels.
    pub max_error_px: f64,
    /// The same over every corner of the used views, outliers included.
    pub mean_error_all_px: f64,
    /// RMS over every corner of the used views, pixels.
    pub rms_error_all_px: f64,
    /// Corners in the final solve.
    pub corners_used: usize,
    /// Corners rejected as outliers.
    pub corners_rejected: usize,
    /// Standard deviations from `J'J` (independent corner noise assumed).
    pub std: IntrinsicsStd,
    /// Largest error of the fitted inverse polynomial over the field of view, pixels.
    pub inverse_poly_max_error_px: f64,
    /// Per-corner residuals `(view, corner, du, dv, inlier)` for reports.
    pub residuals: Vec<(usize, usize, f64, f64, bool)>,
    /// Standard deviations from resampling views (set by the calibration commands).
    pub bootstrap: Option<super::bootstrap::BootstrapStd>,
}

/// One corner's reprojection residual, for the least-squares core.
struct CornerFactor {
    board: [f64; 3],
    observed: [f64; 2],
    rho_lim: f64,
}

impl<T: nalgebra::RealField> Factor<T> for CornerFactor {
    fn residual_func(&self, params: &[DVector<T>]) -> DVector<T> {
        let intr = model::to_t(&params[0]);
        let p = model::transform(&params[1], self.board);
        model::pixel_residual(model::project(&intr, &p, self.rho_lim), self.observed)
    }
}

/// Add the reprojection residuals of `view`'s corners that `keep` accepts (by corner index),
/// against the parameters `intr` and `pose` (Huber loss of `opts`).
pub(crate) fn add_view_corners(
    problem: &mut Problem,
    pose: &str,
    view: &View,
    board: &[Point3<f64>],
    keep: impl Fn(usize) -> bool,
    rho_lim: f64,
    opts: &IntrinsicsOptions,
) {
    for (i, (o, q)) in view.corners_px.iter().zip(view.board(board)).enumerate() {
        if keep(i) {
            let f = CornerFactor {
                board: [q.x, q.y, q.z],
                observed: [o.x, o.y],
                rho_lim,
            };
            problem.add_residual(2, &["intr", pose], Box::new(f), Some(opts.huber_px));
        }
    }
}

/// Hold the intrinsics' fixed entries: `e` always, the stretch with `fix_stretch`.
pub(crate) fn fix_gauge(problem: &mut Problem, opts: &IntrinsicsOptions) {
    // e = 0 is a gauge, not a restriction: the rotation part of a general stretch is a
    // rotation of the camera about its axis, which the board poses absorb.
    problem.fix("intr", 4);
    if opts.fix_stretch {
        problem.fix("intr", 2);
        problem.fix("intr", 3);
    }
}

/// Linear estimate for a fixed centre: polynomial `[a0, a2, …]` and a pose per view.
struct Linear {
    poly: Vec<f64>,
    poses: Vec<Isometry3<f64>>,
}

/// Scaramuzza's linear solution with the centre at `centre` and no stretch.
fn linear_init(
    views: &[View],
    board: &[Point3<f64>],
    centre: [f64; 2],
    degree: usize,
) -> Option<Linear> {
    struct Partial {
        r11: f64,
        r12: f64,
        r21: f64,
        r22: f64,
        r31: f64,
        r32: f64,
        t1: f64,
        t2: f64,
    }
    let centred = |v: &View| v.centred(board, centre);
    // Solve the unknown t3's and polynomial for given partial poses. Each equation row has
    // nonzeros only in the polynomial columns and its own view's t3, so the normal equations
    // are accumulated row by row instead of forming the tall matrix.
    let solve_poly =
        |parts: &[&Partial], obs: &[Vec<[f64; 4]>]| -> Option<(Vec<f64>, Vec<f64>, f64)> {
            let k = parts.len();
            let nc = degree; // a0, a2..a_deg
            let ncol = nc + k;
            let mut ata = DMatrix::<f64>::zeros(ncol, ncol);
            let mut atb = DVector::<f64>::zeros(ncol);
            let mut btb = 0.0;
            let mut row = vec![0.0; nc + 1];
            for (vi, (p, o)) in parts.iter().zip(obs).enumerate() {
                let tcol = nc + vi;
                for &[u, v, x, y] in o {
                    let aa = p.r21 * x + p.r22 * y + p.t2;
                    let cc = p.r11 * x + p.r12 * y + p.t1;
                    let dd = p.r31 * x + p.r32 * y;
                    let rho = (u * u + v * v).sqrt() / POLY_SCALE;
                    for (coef, side) in [(aa, v), (cc, u)] {
                        // Row: [coef, coef rho^2, .., coef rho^deg | -side at t3 of this view] = side dd.
                        row[0] = coef;
                        for e in 2..=degree {
                            row[e - 1] = coef * rho.powi(e as i32);
                        }
                        row[nc] = -side;
                        let rhs = side * dd;
                        let col = |i: usize| if i < nc { i } else { tcol };
                        for i in 0..=nc {
                            atb[col(i)] += row[i] * rhs;
                            for j in 0..=nc {
                                ata[(col(i), col(j))] += row[i] * row[j];
                            }
                        }
                        btb += rhs * rhs;
                    }
                }
            }
            // Equilibrate, check the conditioning, solve.
            let d: Vec<f64> = (0..ncol).map(|j| ata[(j, j)].sqrt().max(1e-300)).collect();
            let mut scaled = ata.clone();
            for i in 0..ncol {
                for j in 0..ncol {
                    scaled[(i, j)] /= d[i] * d[j];
                }
            }
            let eig = scaled.clone().symmetric_eigenvalues();
            if eig.min().is_nan() || eig.min() <= 1e-12 * eig.max() {
                return None;
            }
            let rhs = DVector::from_iterator(ncol, (0..ncol).map(|i| atb[i] / d[i]));
            let y = scaled.cholesky()?.solve(&rhs);
            let x = DVector::from_iterator(ncol, (0..ncol).map(|i| y[i] / d[i]));
            // |A x - b|^2 = x'A'Ax - 2 x'A'b + b'b.
            let res = (x.dot(&(&ata * &x)) - 2.0 * x.dot(&atb) + btb)
                .max(0.0)
                .sqrt();
            let poly: Vec<f64> = (0..nc)
                .map(|i| {
                    if i == 0 {
                        x[0]
                    } else {
                        x[i] / POLY_SCALE.powi(i as i32 + 1)
                    }
                })
                .collect();
            let t3: Vec<f64> = (0..k).map(|i| x[nc + i]).collect();
            Some((poly, t3, res))
        };

    let mut chosen: Vec<Partial> = Vec::with_capacity(views.len());
    for view in views {
        let o = centred(view);
        let [r11, r12, r21, r22, t1, t2, r31a, r32a] = first_rows(&o)?;
        let mut best: Option<(Partial, f64)> = None;
        for sgn in [1.0, -1.0] {
            let (r31, r32) = (sgn * r31a, sgn * r32a);
            let lam0 = 1.0 / (r11 * r11 + r21 * r21 + r31 * r31).sqrt();
            // The ray's xy direction must point the same way as the pixel's.
            let test: f64 = o
                .iter()
                .map(|&[u, v, x, y]| u * (r11 * x + r12 * y + t1) + v * (r21 * x + r22 * y + t2))
                .sum();
            let lam = if test >= 0.0 { lam0 } else { -lam0 };
            let p = Partial {
                r11: lam * r11,
                r12: lam * r12,
                r21: lam * r21,
                r22: lam * r22,
                r31: lam * r31,
                r32: lam * r32,
                t1: lam * t1,
                t2: lam * t2,
            };
            if let Some((poly, _t3, res)) = solve_poly(&[&p], std::slice::from_ref(&o))
                && poly[0] > 0.0
                && best.as_ref().is_none_or(|b| res < b.1)
            {
                best = Some((p, res));
            }
        }
        let (p, _) = best?;
        chosen.push(p);
    }
    let obs: Vec<Vec<[f64; 4]>> = views.iter().map(centred).collect();
    let parts: Vec<&Partial> = chosen.iter().collect();
    let (poly, t3, _) = solve_poly(&parts, &obs)?;
    if poly[0].is_nan() || poly[0] <= 0.0 {
        return None;
    }
    let poses = chosen
        .iter()
        .zip(&t3)
        .map(|(p, &t3)| {
            let r1 = Vector3::new(p.r11, p.r21, p.r31);
            let r2 = Vector3::new(p.r12, p.r22, p.r32);
            let m = Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]);
            let rot = nearest_rotation(&m).unwrap_or_else(Rotation3::identity);
            let rot = UnitQuaternion::from_rotation_matrix(&rot);
            Isometry3::from_parts(Translation3::new(p.t1, p.t2, t3), rot)
        })
        .collect();
    Some(Linear { poly, poses })
}

/// The scale-free first step of Scaramuzza's linear solution for one view (centred pixels
/// and board points, [`View::centred`]):
/// `[r11, r12, r21, r22, t1, t2]` up to scale from `u (r21 X + r22 Y + t2) = v (r11 X + r12 Y + t1)`,
/// and `(r31, r32)` from orthonormality, up to a common sign.
fn first_rows(o: &[[f64; 4]]) -> Option<[f64; 8]> {
    let mut m = DMatrix::<f64>::zeros(o.len(), 6);
    for (i, &[u, v, x, y]) in o.iter().enumerate() {
        m.row_mut(i)
            .copy_from_slice(&[-v * x, -v * y, u * x, u * y, -v, u]);
    }
    let svd = m.svd(false, true);
    let vt = svd.v_t?;
    let (imin, _) = svd.singular_values.argmin();
    let h = vt.row(imin);
    let (r11, r12, r21, r22, t1, t2) = (h[0], h[1], h[2], h[3], h[4], h[5]);
    let aa = (r12 * r12 + r22 * r22) - (r11 * r11 + r21 * r21);
    let bb = -(r11 * r12 + r21 * r22);
    let r32sq = 0.5 * (-aa + (aa * aa + 4.0 * bb * bb).sqrt());
    let (r31, r32) = if r32sq > 1e-14 {
        let r32 = r32sq.sqrt();
        (bb / r32, r32)
    } else {
        (aa.max(0.0).sqrt(), 0.0)
    };
    Some([r11, r12, r21, r22, t1, t2, r31, r32])
}

/// Largest board tilt (angle between board normal and optical axis) over the views, degrees,
/// from the first linear step with the centre at `centre`.
fn max_board_tilt_deg(views: &[View], board: &[Point3<f64>], centre: [f64; 2]) -> f64 {
    views
        .iter()
        .filter_map(|v| {
            let [r11, r12, r21, r22, _, _, r31, _] = first_rows(&v.centred(board, centre))?;
            let lam2 = 1.0 / (r11 * r11 + r21 * r21 + r31 * r31);
            Some(
                (lam2 * (r11 * r22 - r21 * r12))
                    .abs()
                    .min(1.0)
                    .acos()
                    .to_degrees(),
            )
        })
        .fold(0.0, f64::max)
}

fn intr_vec(centre: [f64; 2], stretch: [f64; 3], poly_a0_a2: &[f64]) -> Vec<f64> {
    let mut v = vec![
        centre[0],
        centre[1],
        stretch[0],
        stretch[1],
        stretch[2],
        poly_a0_a2[0],
    ];
    v.extend(
        poly_a0_a2
            .iter()
            .enumerate()
            .skip(1)
            .map(|(i, a)| a * POLY_SCALE.powi(i as i32 + 1)),
    );
    v
}

fn reprojection_errors(
    intr: &[f64],
    poses: &[Isometry3<f64>],
    views: &[View],
    board: &[Point3<f64>],
    rho_lim: f64,
) -> Vec<Vec<f64>> {
    views
        .iter()
        .zip(poses)
        .map(|(v, t)| {
            v.corners_px
                .iter()
                .zip(v.board(board))
                .map(|(o, q)| {
                    let p = t * q;
                    match model::project_f64(intr, [p.x, p.y, p.z], rho_lim) {
                        Some(px) => (px[0] - o.x).hypot(px[1] - o.y),
                        None => 1e3,
                    }
                })
                .collect()
        })
        .collect()
}

/// The mean, 0 for no values (an error over no corners).
fn mean(v: &[f64]) -> f64 {
    crate::util::mean(v).unwrap_or(0.0)
}

fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
    }
}

/// Calibrate a Scaramuzza camera of `width x height` from board views.
///
/// ```
/// use hmdkit::calib::IntrinsicsOptions;
/// use hmdkit::calib::intrinsics::{View, calibrate};
/// use hmdkit::camera::CameraModel;
/// use rand::SeedableRng;
///
/// // Views of the 6x8 board through the authors' headset camera, from random poses.
/// let (truth, _) = hmdkit::camera::formats::read_camera(
///     std::path::Path::new("fixtures/cameras/eventego3d-intrinsics.json"),
///     None,
/// )?;
/// let target = hmdkit::target::Target::load(std::path::Path::new(
///     "calib_targets/fisheye2-6x8-117mm.yaml",
/// ))?;
/// let board = target.corners_board();
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
/// let poses = hmdkit::synth::board::random_board_poses(&truth, &target, 12, 70.0, &mut rng);
/// let views: Vec<View> = poses
///     .iter()
///     .enumerate()
///     .map(|(i, pose)| {
///         let px = board.iter().map(|p| truth.project(&(pose * p).coords).unwrap()).collect();
///         View::whole(format!("view {i}"), px)
///     })
///     .collect();
/// let fit = calibrate(&views, &board, 640, 480, &IntrinsicsOptions::default())?;
/// // Noise-free corners: the centre comes back to a small fraction of a pixel.
/// let hmdkit::camera::Camera::Scaramuzza(t) = &truth else { unreachable!() };
/// let dc = (fit.camera.centre[0] - t.centre[0]).hypot(fit.camera.centre[1] - t.centre[1]);
/// assert!(dc < 0.05, "centre {dc} px from the truth");
/// # Ok::<(), anyhow::Error>(())
/// ```
pub fn calibrate(
    views: &[View],
    board: &[Point3<f64>],
    width: u32,
    height: u32,
    opts: &IntrinsicsOptions,
) -> Result<Intrinsics> {
    ensure!(
        opts.degree >= 2 && opts.degree <= 8,
        "polynomial degree must be 2..8, got {}",
        opts.degree
    );
    ensure!(
        views.len() >= 3,
        "{} usable view(s): at least 3 are needed",
        views.len()
    );
    for v in views {
        ensure!(
            v.corners_px.len() == v.board(board).len(),
            "{}: {} corners for a board of {}",
            v.name,
            v.corners_px.len(),
            v.board(board).len()
        );
    }
    let rho_lim = 1.5 * (width as f64).hypot(height as f64);

    let image_centre = [0.5 * (width as f64 - 1.0), 0.5 * (height as f64 - 1.0)];
    let tilt = max_board_tilt_deg(views, board, image_centre);
    log::debug!("largest board tilt {tilt:.2} deg");
    // The first linear step measures small tilts poorly (a few degrees of noise), so the
    // threshold sits well above it; real calibration sets tilt boards by 30 deg or more.
    if tilt < FRONTO_PARALLEL_DEG {
        bail!(
            "all views are fronto-parallel (largest board tilt about {tilt:.0} deg, needs {FRONTO_PARALLEL_DEG:.0}): tilt the board in some views"
        );
    }
    let clock = std::time::Instant::now();
    // Centre search on the linear solution, coarse to fine.
    let mut best_c = [0.5 * (width as f64 - 1.0), 0.5 * (height as f64 - 1.0)];
    let mut best: Option<(f64, Linear)> = None;
    let mut span = 0.1 * width.min(height) as f64;
    for _level in 0..4 {
        let base = best_c;
        let cands: Vec<[f64; 2]> = (-2..=2)
            .flat_map(|i| {
                (-2..=2).map(move |j| {
                    [
                        base[0] + i as f64 * span / 2.0,
                        base[1] + j as f64 * span / 2.0,
                    ]
                })
            })
            .collect();
        let scored: Vec<Option<(f64, [f64; 2], Linear)>> = cands
            .par_iter()
            .map(|&c| {
                let lin = linear_init(views, board, c, opts.degree)?;
                let intr = intr_vec(c, [1.0, 0.0, 0.0], &lin.poly);
                let e =
                    mean(&reprojection_errors(&intr, &lin.poses, views, board, rho_lim).concat());
                e.is_finite().then_some((e, c, lin))
            })
            .collect();
        for (e, c, lin) in scored.into_iter().flatten() {
            if best.as_ref().is_none_or(|b| e < b.0) {
                best_c = c;
                best = Some((e, lin));
            }
        }
        span /= 3.0;
    }
    let Some((_, lin)) = best else {
        bail!(
            "the linear initialisation failed for every centre tried: the views do not constrain the model"
        );
    };

    log::debug!("centre search {:.3} s", clock.elapsed().as_secs_f64());
    let mut intr = intr_vec(best_c, [1.0, 0.0, 0.0], &lin.poly);
    let mut poses = lin.poses.clone();
    let mut inlier: Vec<Vec<bool>> = views
        .iter()
        .map(|v| vec![true; v.corners_px.len()])
        .collect();
    let mut used = vec![true; views.len()];
    let mut rejected_because: Vec<Option<String>> = vec![None; views.len()];
    let mut std_devs = None;

    for pass in 0..3 {
        let mut problem = Problem::new();
        problem.add_parameter("intr", DVector::from_vec(intr.clone()));
        for (k, t) in poses.iter().enumerate() {
            if used[k] {
                problem.add_parameter(&format!("pose{k:04}"), pose_vec(t));
            }
        }
        for (k, view) in views.iter().enumerate() {
            if used[k] {
                let name = format!("pose{k:04}");
                add_view_corners(
                    &mut problem,
                    &name,
                    view,
                    board,
                    |i| inlier[k][i],
                    rho_lim,
                    opts,
                );
            }
        }
        fix_gauge(&mut problem, opts);
        problem.solve(opts.max_iterations)?;
        log::debug!("pass {pass} solved {:.3} s", clock.elapsed().as_secs_f64());
        intr = problem.values["intr"].iter().copied().collect();
        for (k, t) in poses.iter_mut().enumerate() {
            if used[k] {
                *t = vec_pose(&problem.values[&format!("pose{k:04}")]);
            }
        }
        std_devs = Some(problem.standard_deviations()?);
        log::debug!("pass {pass} std {:.3} s", clock.elapsed().as_secs_f64());
        if pass == 2 {
            break;
        }
        // Outliers: corners far beyond the robust spread; views with many of them.
        let errs = reprojection_errors(&intr, &poses, views, board, rho_lim);
        let kept: Vec<f64> = (0..views.len())
            .filter(|&k| used[k])
            .flat_map(|k| {
                errs[k]
                    .iter()
                    .zip(&inlier[k])
                    .filter(|(_, ok)| **ok)
                    .map(|(e, _)| *e)
                    .collect::<Vec<_>>()
            })
            .collect();
        let sigma = median(&kept) / 1.1774;
        let thr = (opts.outlier_sigmas * sigma).max(opts.outlier_min_px);
        let mut changed = false;
        for k in 0..views.len() {
            if !used[k] {
                continue;
            }
            for (i, e) in errs[k].iter().enumerate() {
                let ok = *e <= thr;
                if ok != inlier[k][i] {
                    inlier[k][i] = ok;
                    changed = true;
                }
            }
            let bad = inlier[k].iter().filter(|x| !**x).count();
            if bad as f64 > opts.view_outlier_fraction * inlier[k].len() as f64 {
                used[k] = false;
                rejected_because[k] = Some(format!(
                    "{bad} of {} corners above {thr:.2} px",
                    inlier[k].len()
                ));
                changed = true;
            }
        }
        ensure!(
            used.iter().filter(|u| **u).count() >= 3,
            "fewer than 3 views remain after rejecting inconsistent ones: {}",
            rejected_because
                .iter()
                .zip(views)
                .filter_map(|(r, v)| r.as_ref().map(|r| format!("{} ({r})", v.name)))
                .collect::<Vec<_>>()
                .join(", ")
        );
        if !changed {
            break;
        }
    }

    let poly = model::poly_of(&intr);
    let camera = Scaramuzza::with_inverse(
        width,
        height,
        [intr[0], intr[1]],
        [intr[2], intr[3], intr[4]],
        poly,
        Vec::new(),
    )?;
    let (inv, inv_err) =
        camera.fit_inverse_poly(crate::camera::scaramuzza::INVERSE_POLY_TOLERANCE_PX)?;
    let mut camera = camera;
    camera.inv_poly = inv;

    let errs = reprojection_errors(&intr, &poses, views, board, rho_lim);
    let mut kept = Vec::new();
    let mut all = Vec::new();
    let mut reports = Vec::new();
    let mut residuals = Vec::new();
    for (k, view) in views.iter().enumerate() {
        let ek: Vec<f64> = errs[k]
            .iter()
            .zip(&inlier[k])
            .filter(|(_, ok)| **ok)
            .map(|(e, _)| *e)
            .collect();
        if used[k] {
            kept.extend(&ek);
            all.extend(&errs[k]);
            for (i, (o, q)) in view.corners_px.iter().zip(view.board(board)).enumerate() {
                let p = poses[k] * q;
                if let Some(px) = model::project_f64(&intr, [p.x, p.y, p.z], rho_lim) {
                    residuals.push((k, i, px[0] - o.x, px[1] - o.y, inlier[k][i]));
                }
            }
        }
        reports.push(ViewReport {
            name: view.name.clone(),
            used: used[k],
            inlier_corners: if used[k] { ek.len() } else { 0 },
            mean_error_px: mean(&ek),
            rms_error_px: rms(&ek),
            max_error_px: ek.iter().copied().fold(0.0, f64::max),
            rejected_because: rejected_because[k].clone(),
            rejected_corners: (0..inlier[k].len()).filter(|&i| !inlier[k][i]).collect(),
        });
    }
    let sd = std_devs.expect("at least one pass ran");
    let si = &sd["intr"];
    let std = IntrinsicsStd {
        centre: [si[0].unwrap_or(0.0), si[1].unwrap_or(0.0)],
        stretch: [si[2], si[3], si[4]],
        poly: si[POLY_START..]
            .iter()
            .enumerate()
            .map(|(i, s)| {
                s.unwrap_or(0.0)
                    / if i == 0 {
                        1.0
                    } else {
                        POLY_SCALE.powi(i as i32 + 1)
                    }
            })
            .collect(),
    };
    let corners_used = kept.len();
    let corners_rejected: usize = (0..views.len())
        .map(|k| inlier[k].iter().filter(|x| !**x).count())
        .sum();
    Ok(Intrinsics {
        camera,
        poses,
        views: reports,
        mean_error_px: mean(&kept),
        rms_error_px: rms(&kept),
        max_error_px: kept.iter().copied().fold(0.0, f64::max),
        mean_error_all_px: mean(&all),
        rms_error_all_px: rms(&all),
        corners_used,
        corners_rejected,
        std,
        inverse_poly_max_error_px: inv_err,
        residuals,
        bootstrap: None,
    })
}
