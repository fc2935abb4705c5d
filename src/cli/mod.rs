//! The `hmdkit` command line: one file per subcommand, each a thin layer over the library.

mod bench;
mod camera;
mod demo;
mod eval;
mod events;
mod gt;
mod handeye;
mod intrinsics;
mod logger;
mod pose;
mod run;
mod synth;
mod track;

use clap::{CommandFactory, Parser, Subcommand};

/// `--version`: the release, the git commit, the optional features built in, the kernels
/// this CPU runs and the OpenCV linked, which are what a bug report needs.
fn long_version() -> &'static str {
    static TEXT: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    TEXT.get_or_init(|| {
        let features: Vec<&str> = [("ort", cfg!(feature = "ort"))]
            .iter()
            .filter(|f| f.1)
            .map(|f| f.0)
            .collect();
        let opencv = opencv::core::get_version_string().unwrap_or_else(|_| "unknown".into());
        format!(
            "{}\ncommit:   {}\nfeatures: {}\nkernels:  {}\nOpenCV:   {}",
            env!("CARGO_PKG_VERSION"),
            include_str!(concat!(env!("OUT_DIR"), "/git_commit.txt")),
            if features.is_empty() {
                "none (ort off)".to_string()
            } else {
                features.join(", ")
            },
            hmdkit_kernels::kernel_path(),
            opencv
        )
    })
}

/// Calibration, ground truth and real-time pose tools for head-mounted fisheye event cameras.
#[derive(Parser)]
#[command(name = "hmdkit", version, long_version = long_version(), propagate_version = true)]
#[command(after_help = "Start with `hmdkit demo`, then see `hmdkit <command> --help`.")]
struct Cli {
    /// No progress bars.
    #[arg(long, global = true)]
    quiet: bool,
    /// More messages on stderr: -v what each stage does, -vv debugging detail (as
    /// HMDKIT_DEBUG=1). Warnings and errors are always shown.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Calibrate Scaramuzza fisheye intrinsics from checkerboard images or an event recording.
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
    Bench(bench::Args),
    /// Shell completions for hmdkit, on stdout.
    #[command(
        after_help = "Example:\n  hmdkit completions bash > ~/.local/share/bash-completion/completions/hmdkit\n  \
                      hmdkit completions zsh > ~/.zfunc/_hmdkit\n  \
                      hmdkit completions fish > ~/.config/fish/completions/hmdkit.fish"
    )]
    Completions {
        /// The shell: bash, zsh, fish, elvish or powershell.
        shell: clap_complete::Shell,
    },
    /// The manual page (roff) on stdout, or one page per command into a folder.
    #[command(
        after_help = "Example:\n  hmdkit man | man -l -\n  hmdkit man --out man/ && man -l man/hmdkit-intrinsics.1"
    )]
    Man {
        /// Write `hmdkit.1` and a page per subcommand (`hmdkit-intrinsics.1`, ...) here.
        #[arg(long)]
        out: Option<std::path::PathBuf>,
    },
}

/// A duration in milliseconds given on the command line (a clap value parser): finite and from
/// a microsecond to an hour, so that the microsecond arithmetic downstream cannot overflow and
/// a zero or NaN window is refused where it is typed.
fn parse_ms(s: &str) -> Result<f64, String> {
    number_within(
        s,
        1e-3,
        MAX_MS,
        "milliseconds from 0.001 (a microsecond) to 3600000 (an hour)",
    )
}

/// The longest duration an option takes, milliseconds (an hour).
const MAX_MS: f64 = 3_600_000.0;

/// `s` as a number from `lo` to `hi`, else the message `"s": expected <expected>`: the one
/// check behind the numeric value parsers.
fn number_within(s: &str, lo: f64, hi: f64, expected: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if (lo..=hi).contains(&v) => Ok(v),
        _ => Err(format!("{s:?}: expected {expected}")),
    }
}

/// A clap value parser for a finite number from `lo` to `hi`: options whose value scales work
/// or memory (samples, durations, rates) refuse what no session needs, with the range named.
fn number_in(lo: f64, hi: f64) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync {
    move |s: &str| number_within(s, lo, hi, &format!("a number from {lo} to {hi}"))
}

/// [`number_in`] for counts: a whole number from `lo` to `hi`.
fn count_in(lo: usize, hi: usize) -> impl Fn(&str) -> Result<usize, String> + Clone + Send + Sync {
    move |s: &str| match s.trim().parse::<usize>() {
        Ok(v) if (lo..=hi).contains(&v) => Ok(v),
        _ => Err(format!("{s:?}: expected a whole number from {lo} to {hi}")),
    }
}

/// `hmdkit completions`: the script clap_complete writes for `shell`.
/// Where an EE3D sequence is written (`gt ee3d`, `synth egocentric`).
#[derive(clap::Args)]
pub struct Ee3dPlace {
    /// The dataset root; the sequence is written to OUT/NAME and named in OUT/SPLIT.txt.
    #[arg(long)]
    out: std::path::PathBuf,
    /// The sequence's folder name.
    #[arg(long)]
    name: String,
    /// The split list the sequence joins: train, val or test.
    #[arg(long, default_value = "train")]
    split: String,
}

/// `--json`, shared by the subcommands that print a summary without a flag of their own.
#[derive(clap::Args, Clone, Copy, Debug, Default)]
pub struct JsonSummary {
    /// Print the summary as one JSON object on stdout instead of text.
    #[arg(long)]
    json: bool,
}

impl JsonSummary {
    /// Print `value` as JSON when `--json` was given, else the text `text` makes.
    fn print(self, value: serde_json::Value, text: impl FnOnce() -> String) -> anyhow::Result<()> {
        if self.json {
            println!("{}", serde_json::to_string_pretty(&value)?);
        } else {
            println!("{}", text());
        }
        Ok(())
    }
}

fn completions(shell: clap_complete::Shell) -> anyhow::Result<()> {
    clap_complete::generate(shell, &mut Cli::command(), "hmdkit", &mut std::io::stdout());
    Ok(())
}

/// `hmdkit man`: the page of the whole command on stdout, or every page into `out`, each
/// written whole (a temporary file, then renamed).
fn man(out: Option<std::path::PathBuf>) -> anyhow::Result<()> {
    use anyhow::Context;
    let mut cmd = Cli::command();
    cmd.build();
    let Some(dir) = out else {
        let mut page = Vec::new();
        clap_mangen::Man::new(cmd).render(&mut page)?;
        std::io::Write::write_all(&mut std::io::stdout(), &page)?;
        return Ok(());
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    /// Every page of `cmd` and its subcommands, as `(file name, roff)`.
    fn pages(cmd: &clap::Command, out: &mut Vec<(String, Vec<u8>)>) -> anyhow::Result<()> {
        let name = cmd
            .get_display_name()
            .unwrap_or_else(|| cmd.get_name())
            .to_string();
        let mut page = Vec::new();
        clap_mangen::Man::new(cmd.clone()).render(&mut page)?;
        out.push((format!("{name}.1"), page));
        // clap's own `help` subcommands would get pages of their own.
        for sub in cmd
            .get_subcommands()
            .filter(|s| !s.is_hide_set() && s.get_name() != "help")
        {
            pages(sub, out)?;
        }
        Ok(())
    }
    let mut all = Vec::new();
    pages(&cmd, &mut all)?;
    for (name, page) in &all {
        crate::util::write_atomic(&dir.join(name), page)?;
    }
    eprintln!("wrote {} pages to {}", all.len(), dir.display());
    Ok(())
}

/// The folder holding the bundled `fixtures/` and `calib_targets/`: `--root` when given, else
/// the working directory, the folders above the executable (a `target/*/hmdkit` build or an
/// installed copy beside them), and last the source tree it was built from.
fn fixtures_root(given: Option<std::path::PathBuf>) -> anyhow::Result<std::path::PathBuf> {
    let holds =
        |d: &std::path::Path| d.join("fixtures").is_dir() && d.join("calib_targets").is_dir();
    if let Some(r) = given {
        anyhow::ensure!(
            holds(&r),
            "--root {}: no fixtures/ and calib_targets/ there (the folder of hmdkit's source tree)",
            r.display()
        );
        return Ok(r);
    }
    let mut candidates: Vec<std::path::PathBuf> = Vec::new();
    candidates.extend(std::env::current_dir().ok());
    if let Ok(exe) = std::env::current_exe() {
        candidates.extend(exe.ancestors().skip(1).take(4).map(|p| p.to_path_buf()));
    }
    candidates.push(env!("CARGO_MANIFEST_DIR").into());
    candidates.into_iter().find(|d| holds(d)).ok_or_else(|| {
        anyhow::anyhow!(
            "cannot find hmdkit's fixtures/ and calib_targets/ (looked in the working directory, \
             beside the executable and in {}): give --root with the folder of hmdkit's source tree",
            env!("CARGO_MANIFEST_DIR")
        )
    })
}

/// Run the CLI; returns the process exit code. Errors are printed as one chain, no backtrace.
pub fn main() -> i32 {
    let cli = Cli::parse();
    logger::init(cli.verbose);
    let res = match cli.command {
        Command::Intrinsics(a) => intrinsics::run(a, cli.quiet),
        Command::Pose(a) => pose::run(a),
        Command::Handeye(a) => handeye::run(a, cli.quiet),
        Command::Track(a) => track::run(a, cli.quiet),
        Command::Run(a) => run::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Events(c) => events::run(c),
        Command::Gt(c) => gt::run(c, cli.quiet),
        Command::Synth(c) => synth::run(c, cli.quiet),
        Command::Camera(c) => camera::run(c),
        Command::Demo(a) => demo::run(a, cli.quiet),
        Command::Bench(c) => bench::run(c, cli.quiet),
        Command::Completions { shell } => completions(shell),
        Command::Man { out } => man(out),
    };
    match res {
        Ok(()) => 0,
        Err(e) => {
            logger::error(format_args!("{e:#}"));
            1
        }
    }
}
