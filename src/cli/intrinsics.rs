use std::path::PathBuf;

use anyhow::{Context, Result, bail};

use crate::calib::event_frames::EventFrameOptions;
use crate::calib::pipeline::{
    Detections, RecordingReport, calibrate_folder, calibrate_moments, camera_meta,
    detect_in_recording,
};
use crate::calib::{IntrinsicsOptions, compare_models, report::write_report};
use crate::camera::Camera;
use crate::camera::formats::{read_camera, write_camera};
use crate::target::Target;

/// Calibrate Scaramuzza fisheye intrinsics from a folder of checkerboard images or an event
/// recording.
#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["images", "events"])))]
#[command(
    after_help = "Example:\n  hmdkit intrinsics --target calib_targets/fisheye2-6x8-117mm.yaml --images frames/ -o cam.yaml\n\n\
Or from an event recording (no E2VID): hmdkit intrinsics --target T --events session.aedat4 -o cam.yaml\n\n\
Or from E2VID frames of slides: hmdkit intrinsics --target T --images e2vid/ --trails -o cam.yaml\n\n\
Writes cam.yaml (hmdkit YAML; other formats by extension: .txt OCamCalib, .json MATLAB/ocam_python) \
and cam_report.png. Errors are mean and RMS Euclidean reprojection errors in pixels; \
--json prints the summary as one JSON object."
)]
pub struct Args {
    /// Target file (calib_targets/*.yaml).
    #[arg(long)]
    target: PathBuf,
    /// Folder of images (png, jpg, bmp, tif), all of one size.
    #[arg(long)]
    images: Option<PathBuf>,
    /// Calibrate straight from an event recording (.aedat4, .mcap, .raw, .h5): the board
    /// slid in view, held and carried between places.
    #[arg(long)]
    events: Option<PathBuf>,
    /// Events: sensor size WxH, for a recording that does not declare it.
    #[arg(long, value_parser = crate::cli::run::parse_size, requires = "events")]
    sensor: Option<(u32, u32)>,
    /// Events: reconstruction window, milliseconds (default: the board moves 40 px over it, at most the whole moment).
    #[arg(long, requires = "events", value_parser = super::parse_ms)]
    window_ms: Option<f64>,
    /// Events: the moments by hand, seconds from the first event, e.g. 0.3-0.8,1.9-2.4
    /// (default: found from the event rate).
    #[arg(long, requires = "events")]
    slides: Option<String>,
    /// Events: calibrate from the carries between slides too. By default found moments that
    /// move far faster than the others (carries: fast, turning) are left out; they biased the
    /// model in simulated sessions.
    #[arg(long, requires = "events", conflicts_with = "slides")]
    keep_carries: bool,
    /// Output camera file.
    #[arg(short, long)]
    out: PathBuf,
    /// Degree of the polynomial f(rho).
    #[arg(long, default_value_t = 4)]
    degree: usize,
    /// Keep the stretch matrix at the identity.
    #[arg(long)]
    fix_stretch: bool,
    /// Use whole boards only (by default, where the whole board is not found on an image or a
    /// moment's image, the largest part of it that shows is used: close-ups, boards past the
    /// image's edge).
    #[arg(long)]
    whole_boards: bool,
    /// Images: they are frames reconstructed from events of a board slid in front of the
    /// camera (E2VID and the like), whose edges trail along the slide. Fit each corner with
    /// the trail (its direction and length fitted per image) on a patch resampled in the
    /// board's frame, so that slides in one direction do not bias the model. About a second
    /// per image.
    #[arg(long, requires = "images")]
    trails: bool,
    /// Look again for the board where it was not found: a first calibration from the views
    /// found resamples each textured region of such an image (or moment's image) as a pinhole
    /// view looking at it, where the board's lines are straight, and the boards found there
    /// (refined on the image itself, kept where the first model explains their corners as well
    /// as the views found directly) join the final calibration. Default: true for --images,
    /// false with --trails (on frames with long trails the views it adds, oblique ones near the
    /// rim, made the model worse in simulation) and for --events (there the boards the first
    /// look misses are mostly poorly imaged: it found 1 in 29 such moments of 10 simulated
    /// sessions, for about a second).
    #[arg(long, value_name = "true|false")]
    second_look: Option<bool>,
    /// Resamples of the bootstrap over views that gives the reported uncertainty (0: none).
    #[arg(long, default_value_t = IntrinsicsOptions::default().bootstrap_resamples)]
    bootstrap: usize,
    /// Report PNG (default: <out stem>_report.png beside the output); the HTML report, with
    /// every image named and the figures in a table, is written beside it (`.html`).
    #[arg(long)]
    report: Option<PathBuf>,
    /// Write detection overlays here.
    #[arg(long)]
    debug_dir: Option<PathBuf>,
    /// A true camera to compare the result with (synthetic data).
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Print the summary as one JSON object on stdout (the fit statistics the camera file
    /// stores, the model, the timings, the moments of a recording, the comparison with
    /// `--truth`) instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args, quiet: bool) -> Result<()> {
    let quiet = quiet || a.json;
    let target = Target::load(&a.target)?;
    let truth = match &a.truth {
        Some(p) => match read_camera(p, None)?.0 {
            Camera::Scaramuzza(c) => Some(c),
            Camera::Pinhole(_) => bail!("{}: --truth must be a Scaramuzza camera", p.display()),
        },
        None => None,
    };
    let opts = IntrinsicsOptions {
        degree: a.degree,
        fix_stretch: a.fix_stretch,
        bootstrap_resamples: a.bootstrap,
        board_parts: !a.whole_boards,
        trail_fit: a.trails,
        second_look: a.second_look.unwrap_or(a.images.is_some() && !a.trails),
        ..Default::default()
    };
    if let Some(d) = &a.debug_dir {
        std::fs::create_dir_all(d)
            .with_context(|| format!("{}: cannot create folder", d.display()))?;
    }
    let (det, cal, source, rec) = match (&a.images, &a.events) {
        (Some(dir), _) => {
            let (det, cal) = calibrate_folder(dir, &target, &opts, a.debug_dir.as_deref(), quiet)?;
            (
                det,
                cal,
                format!("hmdkit intrinsics --images {}", dir.display()),
                None,
            )
        }
        (None, Some(path)) => {
            let mut fo = EventFrameOptions {
                window_ms: a.window_ms,
                keep_carries: a.keep_carries,
                parts: !a.whole_boards,
                ..Default::default()
            };
            if let Some(s) = &a.slides {
                fo.slides = Some(parse_slides(s)?);
            }
            let (mut det, rec) =
                detect_in_recording(path, a.sensor, &target, &fo, a.debug_dir.as_deref(), quiet)?;
            if !a.json {
                print_moments(&det, &rec);
            }
            let cal = calibrate_moments(path, &mut det, &rec, &target, &opts)?;
            (
                det,
                cal,
                format!("hmdkit intrinsics --events {}", path.display()),
                Some(rec),
            )
        }
        (None, None) => bail!("give --images DIR or --events RECORDING"),
    };
    let meta = camera_meta(&det, &cal, &opts, &source)?;
    let report = a.report.clone().unwrap_or_else(|| {
        let stem = a
            .out
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "camera".into());
        a.out.with_file_name(format!("{stem}_report.png"))
    });
    write_report(&report, &cal, &det.views)?;
    write_camera(&a.out, &Camera::Scaramuzza(cal.camera.clone()), &meta, None)?;
    let vs_truth = truth
        .map(|t| compare_models(&t, &cal.camera, 90.0))
        .transpose()?;
    if a.json {
        let c = &cal.camera;
        let v = serde_json::json!({
            "camera": a.out.display().to_string(),
            "report": report.display().to_string(),
            "command": source,
            "model": {
                "centre": c.centre,
                "stretch": c.stretch,
                "poly": c.poly,
                "inverse_poly_terms": c.inv_poly.len(),
                "max_off_axis_deg": c.max_off_axis().to_degrees(),
            },
            "fit": meta.fit,
            "timings": {
                "read_s": det.timings.read_s,
                "reconstruct_s": rec.as_ref().map(|r| r.reconstruct_s),
                "detect_s": det.timings.detect_s,
                "calibrate_s": det.timings.calibrate_s,
                "second_look_s": det.timings.second_look_s,
            },
            "recording": rec,
            "vs_truth": vs_truth,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    let found = det.status.iter().filter(|s| s.status == "found").count();
    if rec.is_none() {
        let parts: Vec<String> = det
            .status
            .iter()
            .filter(|s| s.detector == Some(crate::target::detect::Detector::SbPart))
            .map(|s| {
                let [r, c] = s.grid.unwrap_or_default();
                format!("{} ({r}x{c})", s.image)
            })
            .collect();
        println!("board found in {found} of {} image(s)", det.status.len());
        if !parts.is_empty() {
            println!(
                "  part of the board in {}: {}",
                parts.len(),
                parts.join(", ")
            );
        }
        for s in det.status.iter().filter(|s| s.status != "found") {
            println!("  {}: {}", s.image, s.status);
        }
    }
    let again: Vec<&str> = det
        .status
        .iter()
        .filter(|s| s.second_look)
        .map(|s| s.image.as_str())
        .collect();
    if !again.is_empty() {
        println!(
            "  found on the second look, through a first calibration: {}",
            again.join(", ")
        );
    }
    for v in cal.views.iter().filter(|v| !v.used) {
        println!(
            "  {}: rejected ({})",
            v.name,
            v.rejected_because.as_deref().unwrap_or("inconsistent")
        );
    }
    println!(
        "mean reprojection error {:.4} px, RMS {:.4} px, max {:.4} px ({} corners kept, {} rejected)",
        cal.mean_error_px,
        cal.rms_error_px,
        cal.max_error_px,
        cal.corners_used,
        cal.corners_rejected
    );
    println!(
        "all corners of the used views: mean {:.4} px, RMS {:.4} px",
        cal.mean_error_all_px, cal.rms_error_all_px
    );
    let c = &cal.camera;
    println!(
        "centre (u, v) = ({:.3}, {:.3}) +- ({:.3}, {:.3}) px; stretch c d e = {:.6} {:.6} {:.6}",
        c.centre[0],
        c.centre[1],
        cal.std.centre[0],
        cal.std.centre[1],
        c.stretch[0],
        c.stretch[1],
        c.stretch[2]
    );
    if let Some(b) = &cal.bootstrap {
        println!(
            "bootstrap over views ({} resamples): centre +- ({:.3}, {:.3}) px; a ray projects to within (1 sigma) {} px, {:.3} px at most",
            b.resamples,
            b.centre[0],
            b.centre[1],
            crate::calib::bootstrap::RAY_ANGLES_DEG
                .iter()
                .zip(&b.ray_px)
                .map(|(a, s)| format!("{s:.3} at {a:.0} deg"))
                .collect::<Vec<_>>()
                .join(", "),
            b.ray_max_px
        );
    }
    println!("poly a0 a2.. = {:?}", [&c.poly[..1], &c.poly[2..]].concat());
    println!(
        "inverse polynomial: {} terms, max error {:.4} px over {:.1} deg off-axis",
        c.inv_poly.len(),
        cal.inverse_poly_max_error_px,
        c.max_off_axis().to_degrees()
    );
    match &rec {
        Some(r) => println!(
            "time: decode {:.2} s, moments and images {:.2} s, detect {:.2} s, second look {:.2} s, calibrate {:.2} s",
            det.timings.read_s,
            r.reconstruct_s,
            det.timings.detect_s,
            det.timings.second_look_s,
            det.timings.calibrate_s
        ),
        None => println!(
            "time: read {:.2} s, detect {:.2} s, second look {:.2} s, calibrate {:.2} s",
            det.timings.read_s,
            det.timings.detect_s,
            det.timings.second_look_s,
            det.timings.calibrate_s
        ),
    }
    if let Some(cmp) = vs_truth {
        println!(
            "vs truth, rays up to {:.0} deg: mean {:.4} px, max {:.4} px after the best rotation ({:.3} deg); raw mean {:.4} px, max {:.4} px",
            cmp.max_off_axis_deg,
            cmp.mean_px,
            cmp.max_px,
            cmp.rotation_deg,
            cmp.raw_mean_px,
            cmp.raw_max_px
        );
    }
    println!("wrote {} and {}", a.out.display(), report.display());
    Ok(())
}

/// `A-B,C-D` (seconds from the recording's first event) as microseconds from it.
pub(crate) fn parse_slides(s: &str) -> Result<Vec<(i64, i64)>> {
    s.split(',')
        .map(|r| {
            let (a, b) = r
                .split_once('-')
                .with_context(|| format!("--slides: '{r}' is not START-END (seconds)"))?;
            let (a, b): (f64, f64) = (
                a.trim()
                    .parse()
                    .with_context(|| format!("--slides: '{a}' is not a number"))?,
                b.trim()
                    .parse()
                    .with_context(|| format!("--slides: '{b}' is not a number"))?,
            );
            anyhow::ensure!(
                a.is_finite() && b.is_finite() && 0.0 <= a && a < b && b <= 1e7,
                "--slides: '{r}' must be START-END with 0 <= START < END <= 1e7 (seconds)"
            );
            Ok(((a * 1e6) as i64, (b * 1e6) as i64))
        })
        .collect()
}

pub(crate) fn print_moments(det: &Detections, r: &RecordingReport) {
    let count = |st: &str| det.status.iter().filter(|s| s.status == st).count();
    let (found, carries) = (count("found"), count("carry"));
    let left_out = match carries {
        0 => String::new(),
        n => format!(" ({n} carries between slides left out; --keep-carries uses them)"),
    };
    println!(
        "{} events, {} moment(s) of motion; board found in {found}{left_out}",
        r.events,
        r.moments.len()
    );
    let t0 = r.first_t_us;
    for (m, st) in r.moments.iter().zip(&det.status) {
        println!(
            "  {}: {:.3}-{:.3} s, image at {:.3} s from {} events over {:.1} ms (moved {:.1} px): {}",
            st.image,
            (m.t_start_us - t0) as f64 * 1e-6,
            (m.t_end_us - t0) as f64 * 1e-6,
            (m.t_ref_us - t0) as f64 * 1e-6,
            m.events,
            m.window_ms,
            m.shift_px,
            st.status
        );
    }
}
