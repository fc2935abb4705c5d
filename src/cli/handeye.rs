use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use nalgebra::Isometry3;
use serde::Serialize;

use crate::calib::handeye::{AverageOptions, Consistency, handeye};
use crate::calib::pipeline::list_images;
use crate::calib::pnp::board_pose;
use crate::camera::Camera;
use crate::camera::formats::{Provenance, read_camera};
use crate::imageio::read_gray;
use crate::synth::board::iso_to_rows;
use crate::target::Target;
use crate::target::detect::{detect_board, detect_boards};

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
    #[arg(long)]
    floor_target: PathBuf,
    #[arg(long)]
    head_target: PathBuf,
    #[arg(short, long)]
    out: PathBuf,
}

fn images(p: &Path) -> Result<Vec<PathBuf>> {
    if p.is_file() {
        Ok(vec![p.to_path_buf()])
    } else {
        list_images(p)
    }
}

fn name(p: &Path) -> String {
    p.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

#[derive(Serialize)]
struct HmdFile {
    convention: &'static str,
    #[serde(rename = "T_event_from_head")]
    t_event_from_head: [[f64; 4]; 4],
    #[serde(rename = "M_E_T_event_from_floor")]
    m_e: [[f64; 4]; 4],
    #[serde(rename = "M_F_T_rgb_from_floor")]
    m_f: [[f64; 4]; 4],
    #[serde(rename = "M_H_T_rgb_from_head")]
    m_h: [[f64; 4]; 4],
    #[serde(rename = "T_floor_from_head")]
    t_floor_from_head: [[f64; 4]; 4],
    event_frames: Vec<Consistency>,
    rgb_images: Vec<Consistency>,
    provenance: Provenance,
}

fn check_size(
    cam: &Camera,
    img: &crate::imageio::GrayImage,
    p: &Path,
    cam_path: &Path,
) -> Result<()> {
    let (w, h) = crate::camera::CameraModel::image_size(cam);
    if (w, h) != (0, 0) && (img.width, img.height) != (w, h) {
        bail!(
            "{}: image is {}x{} but the camera {} is {w}x{h}",
            p.display(),
            img.width,
            img.height,
            cam_path.display()
        );
    }
    Ok(())
}

pub fn run(a: Args) -> Result<()> {
    let (event_cam, _) = read_camera(&a.event_camera, None)?;
    let (rgb_cam, _) = read_camera(&a.rgb_camera, None)?;
    let floor = Target::load(&a.floor_target)?;
    let head = Target::load(&a.head_target)?;
    if floor.inner_corners == head.inner_corners {
        bail!(
            "the floor and head targets have the same size ({}x{}): one image cannot tell them apart",
            floor.inner_corners.rows,
            floor.inner_corners.cols
        );
    }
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
    let mut ev = Vec::new();
    for p in images(&a.event_images)? {
        let img = read_gray(&p)?;
        check_size(&event_cam, &img, &p, &a.event_camera)?;
        match detect_board(&img, &floor)? {
            Some(d) => {
                let pose = board_pose(&event_cam, &floor.corners_board(), &d.corners)
                    .with_context(|| p.display().to_string())?;
                ev.push((name(&p), pose.t_camera_from_board));
            }
            None => eprintln!("warning: {}: floor board not found, skipped", p.display()),
        }
    }
    if ev.is_empty() {
        bail!(
            "{}: the floor board '{}' was not found in any event frame",
            a.event_images.display(),
            floor.name
        );
    }
    let mut rgb: Vec<(String, Isometry3<f64>, Isometry3<f64>)> = Vec::new();
    for p in images(&a.rgb_images)? {
        let img = read_gray(&p)?;
        check_size(&rgb_cam, &img, &p, &a.rgb_camera)?;
        let found = detect_boards(&img, &[&floor, &head])?;
        match (&found[0], &found[1]) {
            (Some(f), Some(h)) => {
                let pf = board_pose(&rgb_cam, &floor.corners_board(), &f.corners)
                    .with_context(|| p.display().to_string())?;
                let ph = board_pose(&rgb_cam, &head.corners_board(), &h.corners)
                    .with_context(|| p.display().to_string())?;
                rgb.push((name(&p), pf.t_camera_from_board, ph.t_camera_from_board));
            }
            _ => eprintln!(
                "warning: {}: {} not found, skipped",
                p.display(),
                if found[0].is_none() {
                    "floor board"
                } else {
                    "head board"
                }
            ),
        }
    }
    if rgb.is_empty() {
        bail!("{}: no RGB image shows both boards", a.rgb_images.display());
    }
    let he = handeye(&ev, &rgb, &AverageOptions::default())?;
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
    let file = HmdFile {
        convention: "T_a_from_b maps points of frame b to frame a (row-major 4x4, metres). \
event: the event camera (x right, y down, z forward); head: the head board; floor: the floor board; \
rgb: the external RGB camera. T_event_from_head = M_CE = M_E * M_F^-1 * M_H.",
        t_event_from_head: iso_to_rows(&he.t_event_from_head),
        m_e: iso_to_rows(&he.t_event_from_floor),
        m_f: iso_to_rows(&he.t_rgb_from_floor),
        m_h: iso_to_rows(&he.t_rgb_from_head),
        t_floor_from_head: iso_to_rows(&he.t_floor_from_head),
        event_frames: he.event_table.clone(),
        rgb_images: he.rgb_table.clone(),
        provenance: Provenance::hmdkit(format!(
            "hmdkit handeye --event-images {} --rgb-images {}",
            a.event_images.display(),
            a.rgb_images.display()
        )),
    };
    crate::util::write_atomic(&a.out, serde_yaml_ng::to_string(&file)?.as_bytes())?;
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
