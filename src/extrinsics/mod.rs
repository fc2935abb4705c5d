//! Extrinsics: the hand-eye chain from the head board to the event camera, and the headset tracked in a
//! multi-camera rig, with its trajectory files.

pub mod capture;
pub mod handeye;
pub mod track;
pub mod trajectory;
