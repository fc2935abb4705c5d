//! All of hmdkit's integration tests, one module per area, in one test binary: each
//! binary links OpenCV and HDF5, so one binary links once instead of once per area.
//! `cargo test --test it AREA::` runs one area (for example `--test it fuzz::`).

mod common;

mod bad_input;
mod cli_errors;
mod detection;
mod easymocap;
mod egocentric;
mod errors;
mod event_formats;
mod events;
mod formats;
mod fuzz;
mod gt;
mod handeye;
mod handeye_events;
mod infer;
mod intrinsics_events;
mod intrinsics_synthetic;
mod json_summaries;
mod live_input;
mod live_view;
mod mask;
mod ocamcalib_reference;
mod pnp;
mod real_fisheye2;
mod report_html;
mod second_look;
mod smpl;
mod track;
mod undistort;
mod visibility;
