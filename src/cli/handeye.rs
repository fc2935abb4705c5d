use std::path::PathBuf;

use anyhow::Result;

use crate::calib::handeye::{handeye_from_images, hmd_yaml, images_of};
use crate::camera::formats::read_camera;
use crate::target::Target;

/// Hand-eye calibration of the headset: M_CE = M_E * M_F^-1 * M_H.
#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  hmdkit handeye --event-camera cam.yaml --event-images e2vid/ \\\n      --rgb-camera rgb.yaml --rgb-images rgb/ \\\n      --floor-target calib_targets/floor.yaml --head-target calib_targets/head.yaml -o hmd.yaml\n\n\
M_E: floor board in the event camera (frames after a diagonal slide); M_F, M_H: floor and head \
boards in one external RGB camera (images showing both; the two targets must differ in size). \
Several images are averaged robustly on SE(3); inconsistent ones are rejected and named."
)]
pub struct Args {
    /// Event-camera calibration (Scaramuzza).
    #[arg(long)]
    event_camera: PathBuf,
    /// Folder (or one image) of event-camera frames showing the floor board.
    #[arg(long)]
    event_images: PathBuf,
    /// External RGB camera calibration (pinhole, hmdkit YAML).
    #[arg(long)]
    rgb_camera: PathBuf,
    /// Folder (or one image) of RGB images showing both boards.
    #[arg(long)]
    rgb_images: PathBuf,
    /// The floor board's target file (seen by the event camera and the RGB camera).
    #[arg(long)]
    floor_target: PathBuf,
    /// The head board's target file (on the headset).
    #[arg(long)]
    head_target: PathBuf,
    /// hmd.yaml to write (M_CE = T_event_from_head, with M_E, M_F, M_H).
    #[arg(short, long)]
    out: PathBuf,
}

pub fn run(a: Args) -> Result<()> {
    let (event_cam, _) = read_camera(&a.event_camera, None)?;
    let (rgb_cam, _) = read_camera(&a.rgb_camera, None)?;
    let floor = Target::load(&a.floor_target)?;
    let head = Target::load(&a.head_target)?;
    for t in [&floor, &head] {
        if t.is_half_turn_symmetric() {
            eprintln!(
                "warning: target '{}' ({}x{} inner corners) looks the same after a half turn: views from \
                 different sides may label it differently (they are then rejected as inconsistent); \
                 a board with one odd and one even number of squares avoids this",
                t.name, t.inner_corners.rows, t.inner_corners.cols
            );
        }
    }
    let he = handeye_from_images(
        &event_cam,
        &images_of(&a.event_images)?,
        &rgb_cam,
        &images_of(&a.rgb_images)?,
        &floor,
        &head,
    )?;
    for (label, table) in [
        ("event frames", &he.event_table),
        ("RGB images", &he.rgb_table),
    ] {
        println!("{label}: deviation from the combined estimate");
        for c in table.iter() {
            println!(
                "  {:<28} {:8.2} mm {:7.3} deg{}",
                c.image,
                c.translation_mm,
                c.rotation_deg,
                if c.used { "" } else { "  REJECTED" }
            );
        }
    }
    let source = format!(
        "hmdkit handeye --event-images {} --rgb-images {}",
        a.event_images.display(),
        a.rgb_images.display()
    );
    crate::util::write_atomic(&a.out, hmd_yaml(&he, &source)?.as_bytes())?;
    let t = he.t_event_from_head.translation.vector;
    println!(
        "T_event_from_head: translation ({:.4}, {:.4}, {:.4}) m, rotation {:.3} deg; wrote {}",
        t.x,
        t.y,
        t.z,
        he.t_event_from_head.rotation.angle().to_degrees(),
        a.out.display()
    );
    Ok(())
}
