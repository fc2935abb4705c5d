//! Extrinsics: a board's pose in one view (any camera model, beyond 90 deg off-axis), the
//! hand-eye chain from the head board to the event camera, and the headset tracked in a
//! multi-camera rig, with its trajectory files.

pub mod capture;
pub mod handeye;
pub mod pnp;
pub mod track;
pub mod trajectory;
