use std::path::PathBuf;

use anyhow::{Context, Result, bail};

use crate::camera::formats::read_camera;
use crate::geometry::pnp::board_pose;
use crate::imageio::read_gray;
use crate::target::Target;
use crate::target::detect::detect_board;

/// Pose of a checkerboard in one image, for any camera model (valid beyond 90 deg off-axis).
#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  hmdkit pose --camera cam.yaml --target calib_targets/fisheye2-6x8-117mm.yaml frame.png\n\n\
Prints T_camera_from_board (row-major 4x4, metres), per-corner reprojection errors and 1-sigma \
standard deviations; --json for machine-readable output."
)]
pub struct Args {
    /// The camera (any format `camera convert` reads).
    #[arg(long)]
    camera: PathBuf,
    /// The board's target file.
    #[arg(long)]
    target: PathBuf,
    /// The image of the board.
    image: PathBuf,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<()> {
    let (camera, _) = read_camera(&a.camera, None)?;
    let target = Target::load(&a.target)?;
    let img = read_gray(&a.image)?;
    let (w, h) = crate::camera::CameraModel::image_size(&camera);
    if (img.width, img.height) != (w, h) {
        bail!(
            "{}: image is {}x{} but the camera {} is {w}x{h}",
            a.image.display(),
            img.width,
            img.height,
            a.camera.display()
        );
    }
    let Some(det) = detect_board(&img, &target).with_context(|| a.image.display().to_string())?
    else {
        bail!(
            "{}: the board '{}' ({}x{} inner corners) was not found; check the image and that the target matches the board: {}",
            a.image.display(),
            target.name,
            target.inner_corners.rows,
            target.inner_corners.cols,
            crate::target::detect::count_hint(std::slice::from_ref(&img), &target)
        );
    };
    let pose = board_pose(&camera, &target.corners_board(), &det.corners)?;
    let m = crate::geometry::iso_to_rows(&pose.t_camera_from_board);
    if a.json {
        let v = serde_json::json!({"image": a.image.display().to_string(), "T_camera_from_board": m, "fit": pose});
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("T_camera_from_board (metres):");
        for r in m {
            println!(
                "  [{:12.8}, {:12.8}, {:12.8}, {:12.6}]",
                r[0], r[1], r[2], r[3]
            );
        }
        let max = pose.residuals_px.iter().copied().fold(0.0, f64::max);
        println!(
            "reprojection error: RMS {:.4} px, max {max:.4} px over {} corners",
            pose.rms_px,
            pose.residuals_px.len()
        );
        println!(
            "1-sigma: rotation {:?} deg, translation {:?} mm",
            pose.std_rotation_deg.map(|x| (x * 1e4).round() / 1e4),
            pose.std_translation_mm.map(|x| (x * 1e3).round() / 1e3)
        );
    }
    Ok(())
}
