//! The Scaramuzza / OCamCalib omnidirectional model, in hmdkit's convention.
//!
//! A pixel `p = (u, v)` maps to sensor-plane coordinates `s = A⁻¹ (p − centre)` with the
//! stretch matrix `A = [[c, d], [e, 1]]`; with `ρ = |s|` the camera-frame ray is
//! `(s.x, s.y, f(ρ))`, `f(ρ) = a0 + a2 ρ² + a3 ρ³ + …` (`a1 = 0`, `a0 > 0`, scene at +z).
//! This is MATLAB's `fisheyeIntrinsics` convention with a 0-based centre; OCamCalib's
//! `calib_results.txt` (rows first, scene at −z) is converted at the file boundary.

use anyhow::{Result, bail, ensure};
use nalgebra::{DMatrix, DVector, Matrix2, Point2, Vector2, Vector3};

use super::CameraModel;

/// Default tolerance of the fitted inverse polynomial, in pixels (max over the field of view).
pub const INVERSE_POLY_TOLERANCE_PX: f64 = 0.01;

/// Scaramuzza camera: polynomial `f(ρ)`, stretch, centre, plus the fitted inverse polynomial.
#[derive(Debug, Clone, PartialEq)]
pub struct Scaramuzza {
    /// Sensor width in pixels.
    pub width: u32,
    /// Sensor height in pixels.
    pub height: u32,
    /// Distortion centre `(u, v)`, 0-based pixels.
    pub centre: [f64; 2],
    /// Stretch `(c, d, e)` of `A = [[c, d], [e, 1]]`.
    pub stretch: [f64; 3],
    /// `f(ρ)` coefficients, ascending, `poly[1] == 0`.
    pub poly: Vec<f64>,
    /// `ρ(θ)` coefficients, ascending, `θ = atan2(z, √(x² + y²))`: the fast projection.
    pub inv_poly: Vec<f64>,
    /// Largest sensor-plane radius the model is used at (the farthest image corner, or where
    /// the polynomial stops being monotone in angle), in pixels.
    pub rho_max: f64,
    /// `θ(ρ)` sampled uniformly on `[0, rho_max]`: brackets for the exact projection.
    theta_table: Vec<f64>,
}

/// Evaluate a polynomial with ascending coefficients.
pub fn polyval(coeffs: &[f64], x: f64) -> f64 {
    coeffs.iter().rev().fold(0.0, |acc, &c| acc * x + c)
}

fn polyval_deriv(coeffs: &[f64], x: f64) -> f64 {
    coeffs
        .iter()
        .enumerate()
        .skip(1)
        .rev()
        .fold(0.0, |acc, (k, &c)| acc * x + k as f64 * c)
}

const TABLE_LEN: usize = 1024;

impl Scaramuzza {
    /// Build a model and fit its inverse polynomial to [`INVERSE_POLY_TOLERANCE_PX`].
    pub fn new(
        width: u32,
        height: u32,
        centre: [f64; 2],
        stretch: [f64; 3],
        poly: Vec<f64>,
    ) -> Result<Self> {
        let mut cam = Self::with_inverse(width, height, centre, stretch, poly, Vec::new())?;
        cam.inv_poly = cam.fit_inverse_poly(INVERSE_POLY_TOLERANCE_PX)?.0;
        Ok(cam)
    }

    /// Build a model with a given inverse polynomial (as read from a file).
    /// An empty `inv_poly` leaves the fast projection unavailable until one is fitted.
    pub fn with_inverse(
        width: u32,
        height: u32,
        centre: [f64; 2],
        stretch: [f64; 3],
        poly: Vec<f64>,
        inv_poly: Vec<f64>,
    ) -> Result<Self> {
        super::check_image_size((width, height))?;
        let all = centre
            .iter()
            .chain(stretch.iter())
            .chain(poly.iter())
            .chain(inv_poly.iter());
        if all.clone().any(|x| !x.is_finite()) {
            bail!("camera parameters contain a non-finite number (NaN or infinity)");
        }
        ensure!(
            poly.len() >= 2,
            "polynomial needs at least a0 and a1, got {} coefficients",
            poly.len()
        );
        ensure!(
            poly[0] > 0.0,
            "a0 = {} must be positive in hmdkit's convention (scene at +z)",
            poly[0]
        );
        ensure!(
            poly[1].abs() <= 1e-12 * poly[0].abs().max(1.0),
            "a1 = {} must be 0",
            poly[1]
        );
        let det = stretch[0] - stretch[1] * stretch[2];
        ensure!(
            det.abs() > 1e-9,
            "stretch matrix [[c, d], [e, 1]] is singular"
        );
        let mut cam = Self {
            width,
            height,
            centre,
            stretch,
            poly,
            inv_poly,
            rho_max: 0.0,
            theta_table: Vec::new(),
        };
        cam.build_domain()?;
        Ok(cam)
    }

    /// The stretch matrix `A`.
    pub fn stretch_matrix(&self) -> Matrix2<f64> {
        Matrix2::new(self.stretch[0], self.stretch[1], self.stretch[2], 1.0)
    }

    /// Sensor-plane coordinates of a pixel.
    pub fn pixel_to_sensor(&self, px: &Point2<f64>) -> Vector2<f64> {
        let [c, d, e] = self.stretch;
        let du = px.x - self.centre[0];
        let dv = px.y - self.centre[1];
        let det = c - d * e;
        Vector2::new((du - d * dv) / det, (-e * du + c * dv) / det)
    }

    /// Pixel of sensor-plane coordinates.
    pub fn sensor_to_pixel(&self, s: &Vector2<f64>) -> Point2<f64> {
        let [c, d, e] = self.stretch;
        Point2::new(
            c * s.x + d * s.y + self.centre[0],
            e * s.x + s.y + self.centre[1],
        )
    }

    /// `θ(ρ) = atan2(f(ρ), ρ)`: elevation of the ray above the sensor plane.
    pub fn theta_of_rho(&self, rho: f64) -> f64 {
        polyval(&self.poly, rho).atan2(rho)
    }

    /// Off-axis angle (radians) of the ray at sensor radius `ρ`.
    pub fn off_axis_of_rho(&self, rho: f64) -> f64 {
        std::f64::consts::FRAC_PI_2 - self.theta_of_rho(rho)
    }

    /// Largest off-axis angle the model covers (at `rho_max`), radians.
    pub fn max_off_axis(&self) -> f64 {
        self.off_axis_of_rho(self.rho_max)
    }

    fn build_domain(&mut self) -> Result<()> {
        let (w, h) = (self.width as f64, self.height as f64);
        let corners = [
            (-0.5, -0.5),
            (w - 0.5, -0.5),
            (-0.5, h - 0.5),
            (w - 0.5, h - 0.5),
        ];
        let mut rho_lim = corners
            .iter()
            .map(|&(u, v)| self.pixel_to_sensor(&Point2::new(u, v)).norm())
            .fold(0.0, f64::max);
        // Stop where θ(ρ) stops decreasing: past that point the model is not one-to-one.
        let n = 4096;
        let mut prev = self.theta_of_rho(0.0);
        for i in 1..=n {
            let rho = rho_lim * i as f64 / n as f64;
            let t = self.theta_of_rho(rho);
            if t >= prev {
                rho_lim = rho_lim * (i - 1) as f64 / n as f64;
                break;
            }
            prev = t;
        }
        ensure!(
            rho_lim > 1.0,
            "the polynomial is not monotone in angle near the centre: not a usable camera"
        );
        self.rho_max = rho_lim;
        self.theta_table = (0..=TABLE_LEN)
            .map(|i| self.theta_of_rho(rho_lim * i as f64 / TABLE_LEN as f64))
            .collect();
        Ok(())
    }

    /// Exact sensor radius for a ray elevation `θ`: the unique root of
    /// `f(ρ) cos θ − ρ sin θ` on `[0, rho_max]` (the smallest positive one).
    pub fn rho_of_theta(&self, theta: f64) -> Option<f64> {
        let t = &self.theta_table;
        if theta >= t[0] {
            return Some(0.0);
        }
        if theta < t[TABLE_LEN] - 1e-12 {
            return None;
        }
        let theta = theta.max(t[TABLE_LEN]);
        // θ decreases along the table: find i with t[i] >= θ >= t[i + 1].
        let i = t.partition_point(|&x| x >= theta).clamp(1, TABLE_LEN) - 1;
        let step = self.rho_max / TABLE_LEN as f64;
        let (mut lo, mut hi) = (i as f64 * step, (i + 1) as f64 * step);
        let (st, ct) = theta.sin_cos();
        let g = |rho: f64| polyval(&self.poly, rho) * ct - rho * st;
        let dg = |rho: f64| polyval_deriv(&self.poly, rho) * ct - st;
        let g_lo = g(lo);
        let mut rho = 0.5 * (lo + hi);
        for _ in 0..100 {
            let gr = g(rho);
            if gr == 0.0 {
                break;
            }
            if (gr > 0.0) == (g_lo > 0.0) {
                lo = rho;
            } else {
                hi = rho;
            }
            let d = dg(rho);
            let mut next = rho - gr / d;
            if !(next > lo && next < hi && next.is_finite()) {
                next = 0.5 * (lo + hi);
            }
            if (next - rho).abs() <= 1e-14 * self.rho_max {
                rho = next;
                break;
            }
            rho = next;
        }
        Some(rho)
    }

    /// Fast projection through the inverse polynomial (see [`Self::fit_inverse_poly`]).
    pub fn project_fast(&self, p: &Vector3<f64>) -> Option<Point2<f64>> {
        if self.inv_poly.is_empty() {
            return self.project(p);
        }
        let r = (p.x * p.x + p.y * p.y).sqrt();
        let theta = p.z.atan2(r);
        if theta < self.theta_table[TABLE_LEN] - 1e-12 {
            return None;
        }
        if r == 0.0 {
            return Some(Point2::new(self.centre[0], self.centre[1]));
        }
        let rho = polyval(&self.inv_poly, theta);
        Some(self.sensor_to_pixel(&Vector2::new(p.x / r * rho, p.y / r * rho)))
    }

    /// Fit `ρ(θ)` of increasing degree until its largest pixel error over the field of view
    /// is at most `tol_px`. Returns the coefficients and that error.
    pub fn fit_inverse_poly(&self, tol_px: f64) -> Result<(Vec<f64>, f64)> {
        let n = 2000;
        let samples: Vec<(f64, f64)> = (0..=n)
            .map(|i| {
                let rho = self.rho_max * i as f64 / n as f64;
                (self.theta_of_rho(rho), rho)
            })
            .collect();
        // Largest stretch of a unit sensor-plane step, to turn ρ errors into pixels.
        let gain = self.stretch_matrix().singular_values().max();
        let mut best: Option<(Vec<f64>, f64)> = None;
        for degree in 3..=24 {
            let coeffs = lstsq_poly(&samples, degree);
            let err = samples
                .iter()
                .map(|&(t, rho)| (polyval(&coeffs, t) - rho).abs() * gain)
                .fold(0.0, f64::max);
            if best.as_ref().is_none_or(|b| err < b.1) {
                best = Some((coeffs, err));
            }
            if err <= tol_px {
                break;
            }
        }
        let best = best.expect("at least one degree tried");
        ensure!(
            best.1 <= tol_px,
            "inverse polynomial reaches only {:.4} px (tolerance {tol_px} px)",
            best.1
        );
        Ok(best)
    }
}

/// Least-squares polynomial `y(x)` of a given degree (ascending coefficients).
pub fn lstsq_poly(samples: &[(f64, f64)], degree: usize) -> Vec<f64> {
    let xmax = samples.iter().map(|s| s.0.abs()).fold(1e-12, f64::max);
    let a = DMatrix::from_fn(samples.len(), degree + 1, |i, k| {
        (samples[i].0 / xmax).powi(k as i32)
    });
    let b = DVector::from_iterator(samples.len(), samples.iter().map(|s| s.1));
    let svd = a.svd(true, true);
    let sol = svd.solve(&b, 1e-15).expect("SVD computed with U and V");
    (0..=degree).map(|k| sol[k] / xmax.powi(k as i32)).collect()
}

impl CameraModel for Scaramuzza {
    fn image_size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn project(&self, p: &Vector3<f64>) -> Option<Point2<f64>> {
        let r = (p.x * p.x + p.y * p.y).sqrt();
        let norm = (r * r + p.z * p.z).sqrt();
        if norm == 0.0 || !norm.is_finite() {
            return None;
        }
        if r <= 1e-15 * norm {
            return (p.z > 0.0).then(|| Point2::new(self.centre[0], self.centre[1]));
        }
        let rho = self.rho_of_theta(p.z.atan2(r))?;
        Some(self.sensor_to_pixel(&Vector2::new(p.x / r * rho, p.y / r * rho)))
    }

    fn unproject(&self, px: &Point2<f64>) -> Option<Vector3<f64>> {
        let s = self.pixel_to_sensor(px);
        let rho = s.norm();
        if rho.is_nan() || rho > self.rho_max * (1.0 + 1e-12) {
            return None;
        }
        Some(Vector3::new(s.x, s.y, polyval(&self.poly, rho)).normalize())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The authors' published headset intrinsics (0-based centre as in the JSON).
    pub(crate) fn headset() -> Scaramuzza {
        Scaramuzza::new(
            640,
            480,
            [321.3651091048847, 236.25516320600983],
            [1.0, 0.0, 0.0],
            vec![
                161.14670546203945,
                0.0,
                -0.00258314253679925,
                6.035124622290237e-06,
                -2.5573236046748687e-08,
            ],
        )
        .unwrap()
    }

    #[test]
    fn round_trip_every_pixel_in_image_circle() {
        let cam = headset();
        let mut worst: f64 = 0.0;
        for v in 0..480 {
            for u in 0..640 {
                let px = Point2::new(u as f64, v as f64);
                let Some(ray) = cam.unproject(&px) else {
                    continue;
                };
                let back = cam
                    .project(&ray)
                    .expect("ray inside the field of view projects");
                worst = worst.max((back - px).norm());
            }
        }
        assert!(worst <= 1e-6, "worst round trip {worst} px");
    }

    #[test]
    fn round_trip_with_stretch() {
        let cam = Scaramuzza::new(
            640,
            480,
            [318.2, 241.7],
            [1.002, 0.001, -0.0015],
            headset().poly,
        )
        .unwrap();
        for v in (0..480).step_by(7) {
            for u in (0..640).step_by(7) {
                let px = Point2::new(u as f64 + 0.25, v as f64 + 0.5);
                let Some(ray) = cam.unproject(&px) else {
                    continue;
                };
                let back = cam.project(&ray).unwrap();
                assert!((back - px).norm() <= 1e-6, "{px:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn field_of_view_beyond_180_degrees() {
        let cam = headset();
        // Published: 90 deg at about 247 px, 95 deg at about 259 px.
        let rho90 = cam.rho_of_theta(0.0).unwrap();
        assert!((rho90 - 247.0).abs() < 1.5, "{rho90}");
        let rho95 = cam.rho_of_theta(-5f64.to_radians()).unwrap();
        assert!((rho95 - 259.0).abs() < 1.5, "{rho95}");
        // A ray 93 deg off-axis (behind the sensor plane) projects into the image.
        let a = 93f64.to_radians();
        let p = cam.project(&Vector3::new(a.sin(), 0.0, a.cos())).unwrap();
        assert!(cam.in_image(&p) && p.x > 570.0, "{p:?}");
    }

    #[test]
    fn fast_projection_matches_exact_within_tolerance() {
        let cam = headset();
        let (_, err) = cam.fit_inverse_poly(INVERSE_POLY_TOLERANCE_PX).unwrap();
        assert!(err <= INVERSE_POLY_TOLERANCE_PX);
        let mut worst: f64 = 0.0;
        for i in 0..=400 {
            let off = cam.max_off_axis() * i as f64 / 400.0;
            for az in [0.0f64, 1.0, 2.5, 4.0] {
                let ray = Vector3::new(off.sin() * az.cos(), off.sin() * az.sin(), off.cos());
                let a = cam.project(&ray).unwrap();
                let b = cam.project_fast(&ray).unwrap();
                worst = worst.max((a - b).norm());
            }
        }
        assert!(worst <= INVERSE_POLY_TOLERANCE_PX, "{worst}");
    }

    #[test]
    fn published_inverse_polynomial_agrees_with_direct_one() {
        // The authors' 9-term invpol against our exact projection: a check of the conventions.
        let mut cam = headset();
        cam.inv_poly = vec![
            246.6005264081955,
            -144.46050086323186,
            -6.623493739381609,
            -18.73714768763699,
            14.831092227948636,
            2.799534643010187,
            0.22537325854693227,
            -4.961875735775215,
            1.7473552065831635,
        ];
        for off_deg in [0.0f64, 30.0, 60.0, 85.0] {
            let a = off_deg.to_radians();
            let ray = Vector3::new(a.sin() * 0.6, a.sin() * 0.8, a.cos());
            let d = (cam.project(&ray).unwrap() - cam.project_fast(&ray).unwrap()).norm();
            assert!(d < 0.5, "{off_deg} deg: {d} px");
        }
    }

    #[test]
    fn rejects_bad_parameters() {
        assert!(
            Scaramuzza::new(640, 480, [f64::NAN, 240.0], [1.0, 0.0, 0.0], headset().poly).is_err()
        );
        assert!(
            Scaramuzza::new(
                640,
                480,
                [320.0, 240.0],
                [1.0, 0.0, 0.0],
                vec![-160.0, 0.0, 0.001]
            )
            .is_err()
        );
    }
}
