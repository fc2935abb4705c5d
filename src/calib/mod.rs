//! Calibration: the differentiable projection, intrinsics, and comparison with the truth.

pub mod capture;
pub mod compare;
pub mod handeye;
pub mod intrinsics;
pub mod model;
pub mod pipeline;
pub mod pnp;
pub mod report;
pub mod track;
pub mod trajectory;

pub use compare::{ModelComparison, compare_models};
pub use intrinsics::{Intrinsics, IntrinsicsOptions, View, calibrate};
