//! Calibration: the differentiable projection, intrinsics, and comparison with the truth.

pub mod bootstrap;
pub mod capture;
pub mod compare;
pub mod event_corners;
pub mod event_frames;
pub mod event_rest;
pub mod handeye;
pub mod intrinsics;
pub mod model;
pub mod pipeline;
pub mod pnp;
pub mod report;
pub mod report_html;
pub mod second_look;
pub mod track;
pub mod trajectory;

pub use compare::{ModelComparison, compare_models};
pub use intrinsics::{Intrinsics, IntrinsicsOptions, View, calibrate};

/// How far pose `b` is from pose `a`: the translation (mm) and rotation angle (deg) of
/// `a^-1 b`.
pub fn pose_difference(a: &nalgebra::Isometry3<f64>, b: &nalgebra::Isometry3<f64>) -> (f64, f64) {
    let d = a.inverse() * b;
    (
        d.translation.vector.norm() * 1e3,
        d.rotation.angle().to_degrees(),
    )
}
