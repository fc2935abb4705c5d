//! Comparing a recovered camera with the truth.
//!
//! A calibration fixes its camera frame only up to a small rotation (the centre trades
//! against a tilt of the frame), so rays are compared after the best rotation of the
//! recovered frame; the raw figure (no rotation) is reported beside it.

use anyhow::{Result, ensure};
use nalgebra::{DVector, Rotation3, Vector3};
use serde::Serialize;

use crate::camera::diff as model;
use crate::camera::{CameraModel, Scaramuzza};
use crate::solve::{Factor, Problem};

/// Pixel disagreement between two models over a set of rays.
#[derive(Debug, Clone, Serialize)]
pub struct ModelComparison {
    /// Rays compared, and the largest off-axis angle among them (deg).
    pub rays: usize,
    /// The largest off-axis angle among the rays, degrees.
    pub max_off_axis_deg: f64,
    /// After the best rotation of the recovered frame.
    pub mean_px: f64,
    /// The largest disagreement after the best rotation, pixels.
    pub max_px: f64,
    /// Without any rotation.
    pub raw_mean_px: f64,
    /// The largest disagreement without any rotation, pixels.
    pub raw_max_px: f64,
    /// Angle of that best rotation, degrees.
    pub rotation_deg: f64,
}

struct RayFactor {
    ray: [f64; 3],
    truth_px: [f64; 2],
    intr: Vec<f64>,
    rho_lim: f64,
}

impl<T: nalgebra::RealField> Factor<T> for RayFactor {
    fn residual_func(&self, params: &[DVector<T>]) -> DVector<T> {
        let w = [
            params[0][0].clone(),
            params[0][1].clone(),
            params[0][2].clone(),
        ];
        let ray: [T; 3] = std::array::from_fn(|i| T::from_f64(self.ray[i]).expect("f64"));
        let p = model::rotate(w, ray);
        let intr: Vec<T> = self
            .intr
            .iter()
            .map(|x| T::from_f64(*x).expect("f64"))
            .collect();
        model::pixel_residual(model::project(&intr, &p, self.rho_lim), self.truth_px)
    }
}

/// Compare `estimate` with `truth` on rays up to `max_off_axis_deg` that the true camera
/// images inside the sensor.
pub fn compare_models(
    truth: &Scaramuzza,
    estimate: &Scaramuzza,
    max_off_axis_deg: f64,
) -> Result<ModelComparison> {
    let mut rays = Vec::new();
    let mut max_off: f64 = 0.0;
    let steps = (max_off_axis_deg.ceil() as usize).max(1);
    for i in 0..=steps {
        let off = (max_off_axis_deg * i as f64 / steps as f64).to_radians();
        let n_az = if i == 0 { 1 } else { 72 };
        for a in 0..n_az {
            let az = std::f64::consts::TAU * a as f64 / n_az as f64;
            let ray = Vector3::new(off.sin() * az.cos(), off.sin() * az.sin(), off.cos());
            if let Some(px) = truth.project(&ray).filter(|p| truth.in_image(p)) {
                rays.push((ray, px));
                max_off = max_off.max(off.to_degrees());
            }
        }
    }
    ensure!(
        !rays.is_empty(),
        "no ray of the true camera falls inside its image"
    );
    let intr = model::intr_of(estimate);
    let rho_lim = 1.5 * (estimate.width as f64).hypot(estimate.height as f64);
    let err = |rot: &Rotation3<f64>| -> Vec<f64> {
        rays.iter()
            .map(|(ray, px)| {
                let q = rot * ray;
                match model::project_f64(&intr, [q.x, q.y, q.z], rho_lim) {
                    Some(e) => (e[0] - px.x).hypot(e[1] - px.y),
                    None => f64::INFINITY,
                }
            })
            .collect()
    };
    let raw = err(&Rotation3::identity());
    let mut problem = Problem::new();
    problem.add_parameter("w", DVector::zeros(3));
    for (ray, px) in &rays {
        let f = RayFactor {
            ray: [ray.x, ray.y, ray.z],
            truth_px: [px.x, px.y],
            intr: intr.clone(),
            rho_lim,
        };
        problem.add_residual(2, &["w"], Box::new(f), None);
    }
    problem.solve(50)?;
    let w = &problem.values["w"];
    let rot = Rotation3::from_scaled_axis(Vector3::new(w[0], w[1], w[2]));
    let best = err(&rot);
    let stats = |v: &[f64]| {
        (
            v.iter().sum::<f64>() / v.len() as f64,
            v.iter().copied().fold(0.0, f64::max),
        )
    };
    let (mean_px, max_px) = stats(&best);
    let (raw_mean_px, raw_max_px) = stats(&raw);
    Ok(ModelComparison {
        rays: rays.len(),
        max_off_axis_deg: max_off,
        mean_px,
        max_px,
        raw_mean_px,
        raw_max_px,
        rotation_deg: rot.angle().to_degrees(),
    })
}
