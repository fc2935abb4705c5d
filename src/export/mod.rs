//! Files for viewers: MCAP with Foxglove schemas.

pub mod live;
pub mod mcap;
