//! hmdkit: calibration, ground truth and real-time pose tools for head-mounted fisheye
//! event cameras. One module per concern; the `hmdkit` binary is a thin CLI over them.
//! The inference kernels, the only code that needs `unsafe`, are the `hmdkit-kernels` crate.

#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod body;
pub mod calib;
pub mod camera;
pub mod cli;
pub mod error;
pub mod eval;
pub mod events;
pub mod export;
pub mod extrinsics;
pub mod geometry;
pub mod gt;
pub mod imageio;
pub mod infer;
pub mod solve;
pub mod synth;
pub mod target;
pub mod util;
