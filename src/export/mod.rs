//! Files for viewers: MCAP with Foxglove schemas.

pub mod mcap;
