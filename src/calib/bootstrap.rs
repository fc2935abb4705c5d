//! Uncertainty of an intrinsic calibration that repeated calibrations bear out: a bootstrap
//! over views.
//!
//! The `J'J` standard deviations of [`super::Intrinsics::std`] assume every corner's error
//! independent. Corners of one view are not: a view's detection errs together (blur, lighting,
//! the board's flatness, a reconstruction's lag), so a calibration's real spread is larger.
//! Resampling whole views with replacement and refitting (warm-started from the solution, with
//! the same inlier corners) keeps each view's errors together. Reported: the spread of the
//! centre and the polynomial, and most useful, of the pixel each ray across the field of view
//! projects to.

use anyhow::Result;
use nalgebra::{DVector, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::Serialize;

use super::intrinsics::{Intrinsics, IntrinsicsOptions, View, add_view_corners, fix_gauge};
use crate::camera::diff as model;
use crate::camera::{CameraModel, Scaramuzza};
use crate::geometry::pose_vec;
use crate::solve::Problem;

/// Off-axis angles (degrees) at which the projection's spread is reported.
pub const RAY_ANGLES_DEG: [f64; 6] = [0.0, 30.0, 60.0, 75.0, 85.0, 90.0];
/// Azimuths per angle.
const AZIMUTHS: usize = 12;

/// Standard deviations from resampling views.
#[derive(Debug, Clone, Serialize)]
pub struct BootstrapStd {
    /// Resamples that converged, of those tried.
    pub resamples: usize,
    /// 1-sigma of the principal point `(u, v)`, pixels.
    pub centre: [f64; 2],
    /// Of `[a0, a2, a3, ...]`.
    pub poly: Vec<f64>,
    /// Per entry of [`RAY_ANGLES_DEG`]: the RMS over azimuths of the projected pixel's 1-sigma
    /// (the square root of the trace of its 2x2 covariance), pixels.
    pub ray_px: Vec<f64>,
    /// The largest per-ray 1-sigma over every ray up to 90 deg, pixels.
    pub ray_max_px: f64,
}

/// Rays at [`RAY_ANGLES_DEG`] x 12 azimuths, in the camera frame.
pub fn probe_rays() -> Vec<(usize, Vector3<f64>)> {
    let mut out = Vec::new();
    for (i, a) in RAY_ANGLES_DEG.iter().enumerate() {
        let t = a.to_radians();
        for k in 0..AZIMUTHS {
            let phi = k as f64 * std::f64::consts::TAU / AZIMUTHS as f64;
            out.push((
                i,
                Vector3::new(t.sin() * phi.cos(), t.sin() * phi.sin(), t.cos()),
            ));
        }
    }
    out
}

/// Per-ray 1-sigma spread of the pixels that `cams` project the probe rays to (rays a camera
/// cannot project are left out); `(per angle RMS, max)`.
pub fn ray_spread(cams: &[Scaramuzza]) -> (Vec<f64>, f64) {
    let rays = probe_rays();
    let mut per_angle = vec![Vec::new(); RAY_ANGLES_DEG.len()];
    let mut max = 0.0f64;
    for (i, r) in &rays {
        let px: Vec<_> = cams.iter().filter_map(|c| c.project(r)).collect();
        if px.len() < 2 {
            continue;
        }
        let n = px.len() as f64;
        let (mx, my) = (
            px.iter().map(|p| p.x).sum::<f64>() / n,
            px.iter().map(|p| p.y).sum::<f64>() / n,
        );
        let var = px
            .iter()
            .map(|p| (p.x - mx).powi(2) + (p.y - my).powi(2))
            .sum::<f64>()
            / (n - 1.0);
        per_angle[*i].push(var);
        max = max.max(var.sqrt());
    }
    let rms = per_angle
        .iter()
        .map(|v| {
            if v.is_empty() {
                f64::NAN
            } else {
                (v.iter().sum::<f64>() / v.len() as f64).sqrt()
            }
        })
        .collect();
    (rms, max)
}

/// Refit `cal` on `resamples` resamplings of its used views (seeded; deterministic).
pub fn bootstrap(
    cal: &Intrinsics,
    views: &[View],
    board: &[Point3<f64>],
    opts: &IntrinsicsOptions,
    resamples: usize,
    seed: u64,
) -> Result<Option<BootstrapStd>> {
    let used: Vec<usize> = (0..views.len()).filter(|&k| cal.views[k].used).collect();
    if used.len() < 4 || resamples < 2 {
        return Ok(None);
    }
    let cam = &cal.camera;
    let (w, h) = cam.image_size();
    let rho_lim = 1.5 * (w as f64).hypot(h as f64);
    let intr0 = model::intr_of(cam);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let draws: Vec<Vec<usize>> = (0..resamples)
        .map(|_| {
            (0..used.len())
                .map(|_| used[rng.random_range(0..used.len())])
                .collect()
        })
        .collect();
    let fits: Vec<Option<Vec<f64>>> = draws
        .par_iter()
        .map(|draw| {
            let mut problem = Problem::new();
            problem.add_parameter("intr", DVector::from_vec(intr0.clone()));
            for (j, &k) in draw.iter().enumerate() {
                let name = format!("pose{j:04}");
                problem.add_parameter(&name, pose_vec(&cal.poses[k]));
                let rejected = &cal.views[k].rejected_corners;
                let keep = |i: usize| !rejected.contains(&i);
                add_view_corners(&mut problem, &name, &views[k], board, keep, rho_lim, opts);
            }
            fix_gauge(&mut problem, opts);
            // Stopped at a cost change of 1e-6: the parameters then sit far closer to the
            // resample's optimum than the resamples' spread.
            problem.solve_to(opts.max_iterations.min(30), 1e-6).ok()?;
            let v: Vec<f64> = problem.values["intr"].iter().copied().collect();
            v.iter().all(|x| x.is_finite()).then_some(v)
        })
        .collect();
    let fits: Vec<Vec<f64>> = fits.into_iter().flatten().collect();
    if fits.len() < 2 {
        return Ok(None);
    }
    let sd = |f: &dyn Fn(&[f64]) -> f64| {
        let v: Vec<f64> = fits.iter().map(|x| f(x)).collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
    };
    let poly0 = model::poly_of(&intr0);
    let poly: Vec<f64> = (0..poly0.len())
        .filter(|&i| i != 1)
        .map(|i| sd(&|x: &[f64]| model::poly_of(x)[i]))
        .collect();
    let cams: Vec<Scaramuzza> = fits
        .iter()
        .filter_map(|x| {
            Scaramuzza::with_inverse(
                w,
                h,
                [x[0], x[1]],
                [x[2], x[3], x[4]],
                model::poly_of(x),
                Vec::new(),
            )
            .ok()
        })
        .collect();
    let (ray_px, ray_max_px) = ray_spread(&cams);
    Ok(Some(BootstrapStd {
        resamples: fits.len(),
        centre: [sd(&|x: &[f64]| x[0]), sd(&|x: &[f64]| x[1])],
        poly,
        ray_px,
        ray_max_px,
    }))
}
