//! Output for viewers: the Foxglove messages hmdkit sends, MCAP files of them, and the live
//! WebSocket view of `run --live`.

pub mod live;
pub mod mcap;
pub mod messages;
