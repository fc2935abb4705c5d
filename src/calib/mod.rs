//! Intrinsic calibration: the differentiable projection, detection of images and recordings,
//! the fit, its uncertainty and reports, and comparison with the truth. Board poses, the
//! hand-eye chain and tracking are in [`crate::extrinsics`].

pub mod bootstrap;
pub mod compare;
pub mod event_corners;
pub mod event_frames;
pub mod event_rest;
pub mod intrinsics;
pub mod model;
pub mod pipeline;
pub mod report;
pub mod report_html;
pub mod second_look;

pub use compare::{ModelComparison, compare_models};
pub use intrinsics::{Intrinsics, IntrinsicsOptions, View, calibrate};
