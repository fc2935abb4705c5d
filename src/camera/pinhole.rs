//! Pinhole camera with OpenCV's distortion `(k1, k2, p1, p2, k3)`, for the RGB cameras.

use anyhow::{Result, bail};
use nalgebra::{Matrix2, Point2, Vector2, Vector3};

use super::CameraModel;

/// Pinhole camera with OpenCV's five-coefficient distortion.
#[derive(Debug, Clone, PartialEq)]
pub struct Pinhole {
    /// Image width, pixels (0 when unknown).
    pub width: u32,
    /// Image height, pixels (0 when unknown).
    pub height: u32,
    /// Focal lengths `(fx, fy)` in pixels.
    pub focal: [f64; 2],
    /// Principal point `(cx, cy)`, 0-based pixels.
    pub principal: [f64; 2],
    /// `(k1, k2, p1, p2, k3)`.
    pub dist: [f64; 5],
}

impl Pinhole {
    /// A checked pinhole camera.
    pub fn new(
        width: u32,
        height: u32,
        focal: [f64; 2],
        principal: [f64; 2],
        dist: [f64; 5],
    ) -> Result<Self> {
        if focal
            .iter()
            .chain(&principal)
            .chain(&dist)
            .any(|x| !x.is_finite())
        {
            bail!("camera parameters contain a non-finite number (NaN or infinity)");
        }
        if focal[0] <= 0.0 || focal[1] <= 0.0 {
            bail!("focal lengths must be positive, got {focal:?}");
        }
        // 0 x 0 stands for a size the file does not give (EasyMocap's intri.yml without
        // H_/W_): it is taken from the images later.
        if (width, height) != (0, 0) {
            super::check_image_size((width, height))?;
        }
        Ok(Self {
            width,
            height,
            focal,
            principal,
            dist,
        })
    }

    /// Apply the distortion to normalised coordinates.
    pub fn distort(&self, x: Vector2<f64>) -> Vector2<f64> {
        self.distort_with_jacobian(x).0
    }

    /// The distorted normalised coordinates and their 2x2 Jacobian `d(distorted) / d(x)`.
    pub fn distort_with_jacobian(&self, x: Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        let [k1, k2, p1, p2, k3] = self.dist;
        let (u, v) = (x.x, x.y);
        let r2 = u * u + v * v;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let drad = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3);
        let d = Vector2::new(
            u * radial + 2.0 * p1 * u * v + p2 * (r2 + 2.0 * u * u),
            v * radial + p1 * (r2 + 2.0 * v * v) + 2.0 * p2 * u * v,
        );
        let cross = 2.0 * u * v * drad + 2.0 * p1 * u + 2.0 * p2 * v;
        let j = Matrix2::new(
            radial + 2.0 * u * u * drad + 2.0 * p1 * v + 6.0 * p2 * u,
            cross,
            cross,
            radial + 2.0 * v * v * drad + 6.0 * p1 * v + 2.0 * p2 * u,
        );
        (d, j)
    }

    /// Invert [`Self::distort`] by Newton's method.
    pub fn undistort(&self, xd: Vector2<f64>) -> Option<Vector2<f64>> {
        let mut x = xd;
        for _ in 0..50 {
            let (d, j) = self.distort_with_jacobian(x);
            let r = d - xd;
            if r.norm() < 1e-15 {
                return Some(x);
            }
            x -= j.try_inverse()? * r;
        }
        ((self.distort(x) - xd).norm() < 1e-10).then_some(x)
    }
}

impl CameraModel for Pinhole {
    fn image_size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn project(&self, p: &Vector3<f64>) -> Option<Point2<f64>> {
        if p.z <= 0.0 {
            return None;
        }
        let d = self.distort(Vector2::new(p.x / p.z, p.y / p.z));
        Some(Point2::new(
            self.focal[0] * d.x + self.principal[0],
            self.focal[1] * d.y + self.principal[1],
        ))
    }

    fn unproject(&self, px: &Point2<f64>) -> Option<Vector3<f64>> {
        let xd = Vector2::new(
            (px.x - self.principal[0]) / self.focal[0],
            (px.y - self.principal[1]) / self.focal[1],
        );
        let x = self.undistort(xd)?;
        Some(Vector3::new(x.x, x.y, 1.0).normalize())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_inside_image() {
        let cam = Pinhole::new(
            1920,
            1080,
            [1400.0, 1395.0],
            [955.0, 545.0],
            [-0.21, 0.08, 0.0007, -0.0004, -0.01],
        )
        .unwrap();
        for v in (0..1080).step_by(40) {
            for u in (0..1920).step_by(40) {
                let px = Point2::new(u as f64, v as f64);
                let ray = cam.unproject(&px).unwrap();
                let back = cam.project(&ray).unwrap();
                assert!((back - px).norm() < 1e-6, "{px:?} {back:?}");
            }
        }
    }

    #[test]
    fn behind_camera_is_not_imaged() {
        let cam = Pinhole::new(640, 480, [500.0, 500.0], [320.0, 240.0], [0.0; 5]).unwrap();
        assert!(cam.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
    }
}
