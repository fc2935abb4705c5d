//! Rigid motions shared by calibration, synthesis, ground truth and evaluation: the nearest
//! rotation, pose differences, poses as row-major 4x4 matrices and as optimisation vectors,
//! and a board's pose through any camera ([`pnp`]), which intrinsics (the second look) and
//! extrinsics both use.

pub mod pnp;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};

/// The rotation nearest to `m` in the Frobenius norm (SVD, `U diag(1, 1, ±1) V'`, the sign
/// making a proper rotation); `None` when the SVD fails. Used wherever an estimate (a linear
/// solve, a cross-covariance, a file's 3x3) must become a rotation; nalgebra's iterative
/// `from_matrix` starts at the identity and does not reach rotations near 180 deg.
pub fn nearest_rotation(m: &Matrix3<f64>) -> Option<Rotation3<f64>> {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    Some(Rotation3::from_matrix_unchecked(u * d * vt))
}

/// Row-major 4x4 of an isometry (as JSON and YAML files store it).
pub fn iso_to_rows(t: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = t.to_homogeneous();
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

/// Isometry from a row-major 4x4; its rotation is the nearest one to the 3x3 block (a file's
/// rounded digits leave it slightly off).
pub fn rows_to_iso(m: &[[f64; 4]; 4]) -> Isometry3<f64> {
    let r = Matrix3::from_fn(|i, j| m[i][j]);
    let rot = nearest_rotation(&r).unwrap_or_else(Rotation3::identity);
    Isometry3::from_parts(
        Translation3::new(m[0][3], m[1][3], m[2][3]),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// How far pose `b` is from pose `a`: the translation (mm) and rotation angle (deg) of
/// `a^-1 b`.
pub fn pose_difference(a: &nalgebra::Isometry3<f64>, b: &nalgebra::Isometry3<f64>) -> (f64, f64) {
    let d = a.inverse() * b;
    (
        d.translation.vector.norm() * 1e3,
        d.rotation.angle().to_degrees(),
    )
}

/// Pose vector `[rotation vector, translation]` of an isometry.
pub fn pose_vec(t: &Isometry3<f64>) -> nalgebra::DVector<f64> {
    let w = t.rotation.scaled_axis();
    let p = t.translation.vector;
    nalgebra::DVector::from_vec(vec![w.x, w.y, w.z, p.x, p.y, p.z])
}

/// Isometry of a pose vector.
pub fn vec_pose(v: &nalgebra::DVector<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        nalgebra::Translation3::new(v[3], v[4], v[5]),
        nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::new(v[0], v[1], v[2])),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn nearest_rotation_recovers_a_perturbed_rotation_and_fixes_a_reflection() {
        let r = Rotation3::from_axis_angle(&Vector3::y_axis(), 3.0);
        let noisy = r.matrix() + Matrix3::from_fn(|i, j| 1e-3 * ((i * 3 + j) as f64).sin());
        let got = nearest_rotation(&noisy).unwrap();
        assert!(got.angle_to(&r) < 2e-3, "{}", got.angle_to(&r));
        let reflected = r.matrix() * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        let fixed = nearest_rotation(&reflected).unwrap();
        assert!((fixed.matrix().determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rows_round_trip() {
        let t = Isometry3::new(Vector3::new(0.1, -2.0, 3.0), Vector3::new(0.3, 2.9, -0.2));
        let back = rows_to_iso(&iso_to_rows(&t));
        assert!((back.translation.vector - t.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&t.rotation) < 1e-9);
    }
}
