use std::path::PathBuf;

use anyhow::{Context, Result, bail};

use crate::calib::event_frames::EventFrameOptions;
use crate::camera::formats::read_camera;
use crate::extrinsics::handeye::{
    AverageOptions, event_floor_poses_from_images, event_floor_poses_from_recording, handeye,
    hmd_yaml, images_of, rgb_board_poses_from_images,
};
use crate::target::Target;

/// Hand-eye calibration of the headset: M_CE = M_E * M_F^-1 * M_H.
#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("event_input").required(true).args(["event_images", "event_recording"])))]
#[command(
    after_help = "Example:\n  hmdkit handeye --event-camera cam.yaml --event-images e2vid/ \\\n      --rgb-camera rgb.yaml --rgb-images rgb/ \\\n      --floor-target calib_targets/floor.yaml --head-target calib_targets/head.yaml -o hmd.yaml\n\n\
Or straight from the event recording of the slide (no E2VID): --event-recording slide.aedat4 \
instead of --event-images; the board's pose is taken where the last slide ends. With E2VID \
frames, add --trails so that their trail does not pull the pose back along the slide.\n\n\
M_E: floor board in the event camera (frames after a diagonal slide); M_F, M_H: floor and head \
boards in one external RGB camera (images showing both; the two targets must differ in size). \
Several images are averaged robustly on SE(3); inconsistent ones are rejected and named. \
--json prints the summary as one JSON object."
)]
pub struct Args {
    /// Event-camera calibration (Scaramuzza).
    #[arg(long)]
    event_camera: PathBuf,
    /// Folder (or one image) of event-camera frames showing the floor board.
    #[arg(long)]
    event_images: Option<PathBuf>,
    /// Event images: they are reconstructed from events of the board's slide (E2VID and the
    /// like), whose edges trail along it; fit each corner with the trail so that the pose is
    /// where the board came to rest (as `intrinsics --trails`).
    #[arg(long, requires = "event_images")]
    trails: bool,
    /// An event recording (.aedat4, .mcap, .raw, .h5) of the floor board slid diagonally and
    /// left where the RGB images see it: its pose is taken where the last slide ends.
    #[arg(long)]
    event_recording: Option<PathBuf>,
    /// Recording: the slides by hand, seconds from the first event, e.g. 1.2-1.9 (default:
    /// found from the event rate).
    #[arg(long, requires = "event_recording")]
    slides: Option<String>,
    /// Recording: reconstruction window, milliseconds of the board's progress (default: the
    /// board moves 40 px over it).
    #[arg(long, requires = "event_recording", value_parser = super::parse_ms)]
    window_ms: Option<f64>,
    /// Recording: write the image made at the end of every slide, with its corners, here.
    #[arg(long, requires = "event_recording")]
    debug_dir: Option<PathBuf>,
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
    /// Print the summary as one JSON object on stdout (the chain's transforms, each image's
    /// deviation from the combined estimate, the moments of a recording) instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args, quiet: bool) -> Result<()> {
    let quiet = quiet || a.json;
    let (event_cam, _) = read_camera(&a.event_camera, None)?;
    let (rgb_cam, _) = read_camera(&a.rgb_camera, None)?;
    let floor = Target::load(&a.floor_target)?;
    let head = Target::load(&a.head_target)?;
    for t in [&floor, &head] {
        if t.is_half_turn_symmetric() {
            log::warn!(
                "target '{}' ({}x{} inner corners) looks the same after a half turn: views from \
                 different sides may label it differently (they are then rejected as inconsistent); \
                 a board with one odd and one even number of squares avoids this",
                t.name,
                t.inner_corners.rows,
                t.inner_corners.cols
            );
        }
    }
    // The RGB images first: they also check that the two targets differ.
    let rgb = rgb_board_poses_from_images(&rgb_cam, &images_of(&a.rgb_images)?, &floor, &head)?;
    let mut recording = None;
    let (events, event_source) = match (&a.event_images, &a.event_recording) {
        (Some(dir), _) => (
            event_floor_poses_from_images(&event_cam, &images_of(dir)?, &floor, a.trails)?,
            format!("--event-images {}", dir.display()),
        ),
        (None, Some(path)) => {
            let mut fo = EventFrameOptions {
                window_ms: a.window_ms,
                ..Default::default()
            };
            if let Some(s) = &a.slides {
                fo.slides = Some(crate::cli::intrinsics::parse_slides(s)?);
            }
            if let Some(d) = &a.debug_dir {
                std::fs::create_dir_all(d)
                    .with_context(|| format!("{}: cannot create folder", d.display()))?;
            }
            let rest = event_floor_poses_from_recording(
                &event_cam,
                path,
                &floor,
                &fo,
                a.debug_dir.as_deref(),
                quiet,
            )?;
            let (last, pose) = rest.last().clone();
            if !a.json {
                crate::cli::intrinsics::print_moments(&rest.detections, &rest.recording);
                for (name, p) in &rest.poses[..rest.poses.len() - 1] {
                    let (mm, deg) = crate::geometry::pose_difference(p, &pose);
                    println!(
                        "  {name}: the board rests {mm:.1} mm / {deg:.2} deg from where {last} leaves it (not used: the last slide ends where the RGB images see it)"
                    );
                }
                println!("floor board pose taken at the end of {last}");
            }
            recording = Some(serde_json::json!({
                "floor_pose_from": last,
                "recording": rest.recording,
            }));
            (
                vec![(last, pose)],
                format!("--event-recording {}", path.display()),
            )
        }
        (None, None) => bail!("give --event-images DIR or --event-recording REC"),
    };
    let he = handeye(&events, &rgb, &AverageOptions::default())?;
    let source = format!(
        "hmdkit handeye {event_source} --rgb-images {}",
        a.rgb_images.display()
    );
    crate::util::write_atomic(&a.out, hmd_yaml(&he, &source)?.as_bytes())?;
    if a.json {
        use crate::geometry::iso_to_rows;
        let v = serde_json::json!({
            "hmd": a.out.display().to_string(),
            "T_event_from_head": iso_to_rows(&he.t_event_from_head),
            "T_event_from_floor": iso_to_rows(&he.t_event_from_floor),
            "T_floor_from_head": iso_to_rows(&he.t_floor_from_head),
            "event_images": he.event_table,
            "rgb_images": he.rgb_table,
            "event_recording": recording,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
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
