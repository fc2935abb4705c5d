//! Egocentric ground truth: world-frame joints to the headset camera frame and its pixels.

pub mod ee3d;
pub mod mask;
pub mod sequence;
pub mod transform;
pub mod visibility;
