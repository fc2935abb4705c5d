//! The `hmdkit` command line: one file per subcommand, each a thin layer over the library.

mod bench;
mod camera;
mod demo;
mod eval;
mod events;
mod gt;
mod handeye;
mod intrinsics;
mod pose;
mod run;
mod synth;
mod track;

use clap::{Parser, Subcommand};

/// Calibration, ground truth and real-time pose tools for head-mounted fisheye event cameras.
#[derive(Parser)]
#[command(name = "hmdkit", version, propagate_version = true)]
#[command(after_help = "Start with `hmdkit demo`, then see `hmdkit <command> --help`.")]
struct Cli {
    /// No progress bars.
    #[arg(long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Calibrate Scaramuzza fisheye intrinsics from checkerboard images.
    Intrinsics(intrinsics::Args),
    /// Pose of a checkerboard in one image (any camera model, beyond 90 deg off-axis).
    Pose(pose::Args),
    /// Hand-eye chain of the headset: head board to event camera.
    Handeye(handeye::Args),
    /// Track the head board in a calibrated rig: per-frame headset poses.
    Track(track::Args),
    /// 3D pose from an event recording through an ONNX model, in real time.
    Run(run::Args),
    /// MPJPE and PA-MPJPE of predicted poses against ground truth, per joint and action.
    Eval(eval::Args),
    /// Event recordings: what they hold.
    #[command(subcommand)]
    Events(events::Command),
    /// Egocentric ground truth from mocap and the headset trajectory.
    #[command(subcommand)]
    Gt(gt::Command),
    /// Render synthetic scenes with known truth.
    #[command(subcommand)]
    Synth(synth::Command),
    /// Convert camera files, view fisheye images through a calibration, project points.
    #[command(subcommand)]
    Camera(camera::Command),
    /// Run the pipeline end to end on the bundled fixtures and compare with the truth.
    Demo(demo::Args),
    /// Benchmarks (speed as medians, against a baseline in the same process).
    #[command(subcommand)]
    Bench(bench::Command),
}

/// Run the CLI; returns the process exit code. Errors are printed as one chain, no backtrace.
pub fn main() -> i32 {
    let cli = Cli::parse();
    let res = match cli.command {
        Command::Intrinsics(a) => intrinsics::run(a, cli.quiet),
        Command::Pose(a) => pose::run(a),
        Command::Handeye(a) => handeye::run(a),
        Command::Track(a) => track::run(a, cli.quiet),
        Command::Run(a) => run::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Events(c) => events::run(c),
        Command::Gt(c) => gt::run(c, cli.quiet),
        Command::Synth(c) => synth::run(c, cli.quiet),
        Command::Camera(c) => camera::run(c),
        Command::Demo(a) => demo::run(a, cli.quiet),
        Command::Bench(c) => bench::run(c, cli.quiet),
    };
    match res {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("error: {e:#}");
            1
        }
    }
}
