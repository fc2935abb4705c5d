//! The hand-eye chain of the headset: `M_CE = M_E · M_F⁻¹ · M_H` (head board → event camera),
//! from floor-board poses in the event camera (`M_E = T_event_from_floor`) and floor and head
//! board poses in one external RGB camera (`M_F = T_rgb_from_floor`, `M_H = T_rgb_from_head`).
//! Several images are combined by a robust average on SE(3) with a consistency table.

use anyhow::{Result, bail, ensure};
use nalgebra::{Isometry3, Matrix4, Translation3, UnitQuaternion, Vector3, Vector4};
use serde::Serialize;

/// Deviation of one image's estimate from the combined one.
#[derive(Debug, Clone, Serialize)]
pub struct Consistency {
    /// The image's name.
    pub image: String,
    /// Translation difference, mm, and rotation difference, degrees.
    pub translation_mm: f64,
    /// Rotation difference, degrees.
    pub rotation_deg: f64,
    /// Whether the image's estimate took part in the average.
    pub used: bool,
}

/// Thresholds for rejecting an image from the average.
#[derive(Debug, Clone, Serialize)]
pub struct AverageOptions {
    /// An estimate is rejected beyond `max(min, sigmas × median deviation)`.
    pub sigmas: f64,
    /// Smallest translation threshold, millimetres.
    pub min_translation_mm: f64,
    /// Smallest rotation threshold, degrees.
    pub min_rotation_deg: f64,
}

impl Default for AverageOptions {
    fn default() -> Self {
        Self {
            sigmas: 4.0,
            min_translation_mm: 5.0,
            min_rotation_deg: 0.5,
        }
    }
}

fn mean_of(poses: &[&Isometry3<f64>]) -> Isometry3<f64> {
    // Translation: mean; rotation: the chordal L2 mean (principal eigenvector of Σ q qᵀ).
    let t = poses
        .iter()
        .map(|p| p.translation.vector)
        .sum::<Vector3<f64>>()
        / poses.len() as f64;
    let mut m = Matrix4::<f64>::zeros();
    for p in poses {
        let q = p.rotation.coords;
        m += q * q.transpose();
    }
    let eig = m.symmetric_eigen();
    let (imax, _) = eig.eigenvalues.argmax();
    let q: Vector4<f64> = eig.eigenvectors.column(imax).into_owned();
    let rot = UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(q));
    Isometry3::from_parts(Translation3::from(t), rot)
}

/// Robust average of pose estimates: mean, reject outliers, mean of the rest.
pub fn robust_average(
    named: &[(String, Isometry3<f64>)],
    opts: &AverageOptions,
) -> Result<(Isometry3<f64>, Vec<Consistency>)> {
    ensure!(!named.is_empty(), "no pose to average");
    let mut used = vec![true; named.len()];
    // Start from the medoid (the estimate closest to all others), so that one outlier cannot
    // drag the reference; then alternate rejection and the mean of the rest.
    let score = |p: &Isometry3<f64>| -> f64 {
        named
            .iter()
            .map(|n| {
                let (t, r) = crate::geometry::pose_difference(p, &n.1);
                t + 10.0 * r
            })
            .sum()
    };
    let mut mean = named
        .iter()
        .map(|n| n.1)
        .min_by(|a, b| score(a).total_cmp(&score(b)))
        .expect("not empty");
    for _ in 0..4 {
        let devs: Vec<(f64, f64)> = named
            .iter()
            .map(|n| crate::geometry::pose_difference(&mean, &n.1))
            .collect();
        let tm: Vec<f64> = devs.iter().map(|d| d.0).collect();
        let rm: Vec<f64> = devs.iter().map(|d| d.1).collect();
        let thr_t = (opts.sigmas * crate::util::median(&tm)).max(opts.min_translation_mm);
        let thr_r = (opts.sigmas * crate::util::median(&rm)).max(opts.min_rotation_deg);
        let next: Vec<bool> = devs.iter().map(|d| d.0 <= thr_t && d.1 <= thr_r).collect();
        if next.iter().all(|u| !u) {
            bail!(
                "the estimates disagree with each other beyond {thr_t:.1} mm / {thr_r:.2} deg: no consistent subset"
            );
        }
        let changed = next != used;
        used = next;
        mean = mean_of(
            &named
                .iter()
                .zip(&used)
                .filter(|(_, u)| **u)
                .map(|(n, _)| &n.1)
                .collect::<Vec<_>>(),
        );
        if !changed {
            break;
        }
    }
    let table = named
        .iter()
        .zip(&used)
        .map(|(n, u)| {
            let (t, r) = crate::geometry::pose_difference(&mean, &n.1);
            Consistency {
                image: n.0.clone(),
                translation_mm: t,
                rotation_deg: r,
                used: *u,
            }
        })
        .collect();
    Ok((mean, table))
}

/// The result of `hmdkit handeye`.
#[derive(Debug, Clone)]
pub struct HandEye {
    /// `M_CE = T_event_from_head`.
    pub t_event_from_head: Isometry3<f64>,
    /// `M_E = T_event_from_floor` (combined over the event frames).
    pub t_event_from_floor: Isometry3<f64>,
    /// `M_F⁻¹ · M_H = T_floor_from_head` (combined over the RGB images).
    pub t_floor_from_head: Isometry3<f64>,
    /// `M_F`, `M_H` of the RGB image closest to the combined `T_floor_from_head`.
    pub t_rgb_from_floor: Isometry3<f64>,
    /// `M_H` of that RGB image: `T_rgb_from_head`.
    pub t_rgb_from_head: Isometry3<f64>,
    /// Each event image's deviation from the combined `T_event_from_floor`.
    pub event_table: Vec<Consistency>,
    /// Each RGB image's deviation from the combined `T_floor_from_head`.
    pub rgb_table: Vec<Consistency>,
}

/// Combine the board poses into the hand-eye chain.
pub fn handeye(
    event_floor: &[(String, Isometry3<f64>)],
    rgb_floor_head: &[(String, Isometry3<f64>, Isometry3<f64>)],
    opts: &AverageOptions,
) -> Result<HandEye> {
    ensure!(
        !event_floor.is_empty(),
        "no event-camera frame with the floor board"
    );
    ensure!(!rgb_floor_head.is_empty(), "no RGB image with both boards");
    let (m_e, event_table) = robust_average(event_floor, opts)?;
    let rel: Vec<(String, Isometry3<f64>)> = rgb_floor_head
        .iter()
        .map(|(n, f, h)| (n.clone(), f.inverse() * h))
        .collect();
    let (f_h, rgb_table) = robust_average(&rel, opts)?;
    let best = rgb_table
        .iter()
        .enumerate()
        .filter(|(_, c)| c.used)
        .min_by(|a, b| {
            (a.1.translation_mm + a.1.rotation_deg * 10.0)
                .total_cmp(&(b.1.translation_mm + b.1.rotation_deg * 10.0))
        })
        .map(|(i, _)| i)
        .expect("at least one used");
    Ok(HandEye {
        t_event_from_head: m_e * f_h,
        t_event_from_floor: m_e,
        t_floor_from_head: f_h,
        t_rgb_from_floor: rgb_floor_head[best].1,
        t_rgb_from_head: rgb_floor_head[best].2,
        event_table,
        rgb_table,
    })
}

// ---- from images -------------------------------------------------------------------------

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::calib::pipeline::list_images;
use crate::camera::Camera;
use crate::camera::formats::Provenance;
use crate::geometry::iso_to_rows;
use crate::geometry::pnp::board_pose_estimate;
use crate::imageio::read_gray;
use crate::target::Target;
use crate::target::detect::{GridMismatches, detect_board, detect_boards};

/// Image files of a folder, or the one file given.
pub fn images_of(p: &Path) -> std::result::Result<Vec<PathBuf>, crate::error::FileError> {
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

fn check_size(cam: &Camera, img: &crate::imageio::GrayImage, p: &Path) -> Result<()> {
    let (w, h) = crate::camera::CameraModel::image_size(cam);
    if (w, h) != (0, 0) && (img.width, img.height) != (w, h) {
        bail!(
            "{}: image is {}x{} but the camera is {w}x{h}",
            p.display(),
            img.width,
            img.height
        );
    }
    Ok(())
}

/// Floor-board poses in the event camera, one per frame where the board is found; frames
/// without it are skipped with a warning on stderr. With `trails`, the frames are
/// reconstructed from events of the board's slide (E2VID and the like) and each corner is
/// fitted with the trail ([`crate::target::board_frame::refine_with_trail`]), so the pose is
/// where the board came to rest rather than part-way back along the slide.
pub fn event_floor_poses_from_images(
    event_camera: &Camera,
    event_images: &[PathBuf],
    floor: &Target,
    trails: bool,
) -> Result<Vec<(String, Isometry3<f64>)>> {
    let mut ev = Vec::new();
    let mismatched = GridMismatches::default();
    for p in event_images {
        let img = read_gray(p)?;
        check_size(event_camera, &img, p)?;
        let Some(found) = mismatched.skip(&p.display(), detect_board(&img, floor))? else {
            continue;
        };
        match found {
            Some(d) => {
                let d = if trails {
                    crate::calib::pipeline::with_trail(&img, d, p, None).0
                } else {
                    d
                };
                let pose = board_pose_estimate(event_camera, &floor.corners_board(), &d.corners)
                    .with_context(|| p.display().to_string())?;
                ev.push((name(p), pose));
            }
            None => log::warn!("{}: floor board not found, skipped", p.display()),
        }
    }
    mismatched.fail_if_every_image(event_images.len())?;
    if ev.is_empty() {
        bail!(
            "the floor board '{}' was not found in any of the {} event frame(s)",
            floor.name,
            event_images.len()
        );
    }
    Ok(ev)
}

/// Where the floor board came to rest in an event recording.
pub struct RestPoses {
    /// Every moment of motion, with its image made where the motion ends.
    pub detections: crate::calib::pipeline::Detections,
    /// What was read from the recording and the moments found in it.
    pub recording: crate::calib::pipeline::RecordingReport,
    /// `(moment name, T_event_from_floor at its end)` of every moment showing the board.
    pub poses: Vec<(String, Isometry3<f64>)>,
}

impl RestPoses {
    /// The board's final place: the end of the last moment that shows it (the paper's
    /// procedure slides the board and leaves it there for the RGB images).
    pub fn last(&self) -> &(String, Isometry3<f64>) {
        self.poses.last().expect("at least one pose")
    }
}

/// The floor board's pose at the end of each slide of an event recording (where the board
/// came to rest, [`crate::calib::event_rest`]). A recording that does not declare its sensor
/// size is taken to be the camera's.
pub fn event_floor_poses_from_recording(
    event_camera: &Camera,
    path: &Path,
    floor: &Target,
    opts: &crate::calib::event_frames::EventFrameOptions,
    debug_dir: Option<&Path>,
    quiet: bool,
) -> Result<RestPoses> {
    let (w, h) = crate::camera::CameraModel::image_size(event_camera);
    let camera_size = ((w, h) != (0, 0)).then_some((w, h));
    let opts = crate::calib::event_frames::EventFrameOptions {
        at_rest: true,
        ..opts.clone()
    };
    let (detections, recording) = crate::calib::pipeline::detect_in_recording(
        path,
        camera_size,
        floor,
        &opts,
        debug_dir,
        quiet,
    )?;
    if let Some(size) = camera_size
        && (detections.width, detections.height) != size
    {
        bail!(
            "{}: the sensor is {}x{} but the event camera is {}x{}",
            path.display(),
            detections.width,
            detections.height,
            size.0,
            size.1
        );
    }
    if recording.moments.is_empty() {
        bail!(
            "{}: no moment of motion found in {} events (slide the floor board in view, then leave it; --slides gives the slide by hand)",
            path.display(),
            recording.events
        );
    }
    let mut poses = Vec::new();
    for v in &detections.views {
        let pose = board_pose_estimate(event_camera, &floor.corners_board(), &v.corners_px)
            .with_context(|| format!("{}: {}", path.display(), v.name))?;
        poses.push((v.name.clone(), pose));
    }
    if poses.is_empty() {
        bail!(
            "{}: the floor board '{}' was not found at the end of any of the {} moment(s) of motion; check the target file, or look at the images --debug-dir writes",
            path.display(),
            floor.name,
            recording.moments.len()
        );
    }
    Ok(RestPoses {
        detections,
        recording,
        poses,
    })
}

/// One RGB image's board poses: `(image, T_rgb_from_floor, T_rgb_from_head)`.
pub type RgbBoards = (String, Isometry3<f64>, Isometry3<f64>);

/// RGB images' floor and head board poses;
/// images without both boards are skipped with a warning on stderr.
pub fn rgb_board_poses_from_images(
    rgb_camera: &Camera,
    rgb_images: &[PathBuf],
    floor: &Target,
    head: &Target,
) -> Result<Vec<RgbBoards>> {
    if floor.inner_corners == head.inner_corners {
        bail!(
            "the floor and head targets have the same size ({}x{}): one image cannot tell them apart",
            floor.inner_corners.rows,
            floor.inner_corners.cols
        );
    }
    let mut rgb = Vec::new();
    let mismatched = GridMismatches::default();
    for p in rgb_images {
        let img = read_gray(p)?;
        check_size(rgb_camera, &img, p)?;
        let Some(found) = mismatched.skip(&p.display(), detect_boards(&img, &[floor, head]))?
        else {
            continue;
        };
        match (&found[0], &found[1]) {
            (Some(f), Some(h)) => {
                let pf = board_pose_estimate(rgb_camera, &floor.corners_board(), &f.corners)
                    .with_context(|| p.display().to_string())?;
                let ph = board_pose_estimate(rgb_camera, &head.corners_board(), &h.corners)
                    .with_context(|| p.display().to_string())?;
                rgb.push((name(p), pf, ph));
            }
            _ => log::warn!(
                "{}: {} not found, skipped",
                p.display(),
                if found[0].is_none() {
                    "floor board"
                } else {
                    "head board"
                }
            ),
        }
    }
    mismatched.fail_if_every_image(rgb_images.len())?;
    if rgb.is_empty() {
        bail!(
            "none of the {} RGB image(s) shows both boards",
            rgb_images.len()
        );
    }
    Ok(rgb)
}

/// Detect the boards, solve every pose and combine them. Images where a board is missing are
/// skipped with a warning on stderr.
pub fn handeye_from_images(
    event_camera: &Camera,
    event_images: &[PathBuf],
    rgb_camera: &Camera,
    rgb_images: &[PathBuf],
    floor: &Target,
    head: &Target,
) -> Result<HandEye> {
    // The RGB images first: they also check that the two targets differ.
    let rgb = rgb_board_poses_from_images(rgb_camera, rgb_images, floor, head)?;
    let ev = event_floor_poses_from_images(event_camera, event_images, floor, false)?;
    handeye(&ev, &rgb, &AverageOptions::default())
}

#[derive(Serialize)]
struct HmdFile<'a> {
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
    event_frames: &'a [Consistency],
    rgb_images: &'a [Consistency],
    provenance: Provenance,
}

/// The `hmd.yaml` text of a result.
pub fn hmd_yaml(he: &HandEye, source: &str) -> Result<String> {
    let file = HmdFile {
        convention: "T_a_from_b maps points of frame b to frame a (row-major 4x4, metres). \
event: the event camera (x right, y down, z forward); head: the head board; floor: the floor board; \
rgb: the external RGB camera. T_event_from_head = M_CE = M_E * M_F^-1 * M_H.",
        t_event_from_head: iso_to_rows(&he.t_event_from_head),
        m_e: iso_to_rows(&he.t_event_from_floor),
        m_f: iso_to_rows(&he.t_rgb_from_floor),
        m_h: iso_to_rows(&he.t_rgb_from_head),
        t_floor_from_head: iso_to_rows(&he.t_floor_from_head),
        event_frames: &he.event_table,
        rgb_images: &he.rgb_table,
        provenance: Provenance::hmdkit(source),
    };
    Ok(serde_yaml_ng::to_string(&file)?)
}

/// `T_event_from_head` (`M_CE`) from an `hmd.yaml` written by `hmdkit handeye`.
pub fn read_hmd(path: &Path) -> std::result::Result<Isometry3<f64>, crate::error::FileError> {
    read_hmd_inner(path).map_err(|e| crate::error::FileError::malformed(path, e))
}

fn read_hmd_inner(path: &Path) -> Result<Isometry3<f64>> {
    let hmd: serde_yaml_ng::Value =
        serde_yaml_ng::from_str(&crate::error::read_text(path)?).context("not a YAML file")?;
    let m: [[f64; 4]; 4] = serde_yaml_ng::from_value(hmd["T_event_from_head"].clone())
        .context("no 4x4 T_event_from_head (write it with hmdkit handeye)")?;
    crate::extrinsics::trajectory::rigid(&m, &|| "T_event_from_head".to_string())
}
