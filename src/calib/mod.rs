//! Intrinsic calibration: detection of images and recordings, the fit (through the
//! differentiable projection of [`crate::camera::diff`]), its uncertainty and reports, and
//! comparison with the truth. Board poses are in [`crate::geometry::pnp`], the hand-eye chain
//! and tracking in [`crate::extrinsics`].

pub mod bootstrap;
pub mod compare;
pub mod event_corners;
pub mod event_frames;
pub mod event_rest;
pub mod intrinsics;
pub mod pipeline;
pub mod report;
pub mod report_html;
pub mod second_look;

pub use compare::{ModelComparison, compare_models};
pub use intrinsics::{Intrinsics, IntrinsicsOptions, View, calibrate};
