use std::path::PathBuf;

use anyhow::{Result, bail};

use crate::calib::pipeline::{calibrate_folder, camera_meta};
use crate::calib::{IntrinsicsOptions, compare_models, report::write_report};
use crate::camera::Camera;
use crate::camera::formats::{read_camera, write_camera};
use crate::target::Target;

/// Calibrate Scaramuzza fisheye intrinsics from a folder of checkerboard images.
#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  hmdkit intrinsics --target calib_targets/fisheye2-6x8-117mm.yaml --images frames/ -o cam.yaml\n\n\
Writes cam.yaml (hmdkit YAML; other formats by extension: .txt OCamCalib, .json MATLAB/ocam_python) \
and cam_report.png. Errors are mean and RMS Euclidean reprojection errors in pixels."
)]
pub struct Args {
    /// Target file (calib_targets/*.yaml).
    #[arg(long)]
    target: PathBuf,
    /// Folder of images (png, jpg, bmp, tif), all of one size.
    #[arg(long)]
    images: PathBuf,
    /// Output camera file.
    #[arg(short, long)]
    out: PathBuf,
    /// Degree of the polynomial f(rho).
    #[arg(long, default_value_t = 4)]
    degree: usize,
    /// Keep the stretch matrix at the identity.
    #[arg(long)]
    fix_stretch: bool,
    /// Report PNG (default: <out stem>_report.png beside the output).
    #[arg(long)]
    report: Option<PathBuf>,
    /// Write detection overlays here.
    #[arg(long)]
    debug_dir: Option<PathBuf>,
    /// A true camera to compare the result with (synthetic data).
    #[arg(long)]
    truth: Option<PathBuf>,
}

pub fn run(a: Args, quiet: bool) -> Result<()> {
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
        ..Default::default()
    };
    let (det, cal) = calibrate_folder(&a.images, &target, &opts, a.debug_dir.as_deref(), quiet)?;
    let meta = camera_meta(
        &det,
        &cal,
        &opts,
        &format!("hmdkit intrinsics --images {}", a.images.display()),
    )?;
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
    let found = det.status.iter().filter(|s| s.status == "found").count();
    println!("board found in {found} of {} image(s)", det.status.len());
    for s in det.status.iter().filter(|s| s.status != "found") {
        println!("  {}: {}", s.image, s.status);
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
    println!("poly a0 a2.. = {:?}", [&c.poly[..1], &c.poly[2..]].concat());
    println!(
        "inverse polynomial: {} terms, max error {:.4} px over {:.1} deg off-axis",
        c.inv_poly.len(),
        cal.inverse_poly_max_error_px,
        c.max_off_axis().to_degrees()
    );
    println!(
        "time: read {:.2} s, detect {:.2} s, calibrate {:.2} s",
        det.timings.read_s, det.timings.detect_s, det.timings.calibrate_s
    );
    if let Some(t) = truth {
        let cmp = compare_models(&t, c, 90.0)?;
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
