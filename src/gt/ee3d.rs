//! The authors' EE3D dataset layout (EventEgo3D++ loaders), written from hmdkit's ground truth:
//! per sequence `event_meta.json`, `synced_local_pose_gt.pickle`, `synced_pose_gt.pickle`,
//! `marker_to_fisheye_matrix.pickle`, `valid_joints/<frame>.json`,
//! `Blender_Segmentation/<frame>/Segmentation/Image0003.jpg`; at the root the split lists.
//! `<frame>` is the frame index without padding. Pickles are protocol 3 and hold numpy arrays
//! (built by `numpy.array(numpy.ndarray(shape, '<f8', bytes))`, so they are writable).

use std::path::Path;

use anyhow::{Context, Result, bail, ensure};
use nalgebra::{Isometry3, Vector3};

use super::sequence::Sequence;
use crate::body::skeleton::JOINTS;
use crate::camera::CameraModel;
use crate::extrinsics::trajectory::TrajectoryRow;
use crate::geometry::iso_to_rows;
use crate::util::pickle::{Py, pickle};

fn mat4(m: &Isometry3<f64>) -> Py {
    Py::Array(
        vec![4, 4],
        iso_to_rows(m).iter().flatten().copied().collect(),
    )
}

/// How `ego_j2d` is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum J2dConvention {
    /// As the authors' training code computes 2D joints from 3D ones, so that its 2D loss is
    /// zero on a perfect prediction: the camera-frame point rotated 180 deg about x (their
    /// loader), z negated, projected with the centre of the JSON file hmdkit writes for their
    /// code (`camera convert cam.yaml intrinsics.json`: 1-based, which their code uses as
    /// 0-based), then `v = H - v`. For a centred, unstretched lens this is hmdkit's pixel
    /// plus `(1, H - 1 - 2 cy)`.
    Authors,
    /// hmdkit's pixels: 0-based, rows as the sensor (and the events and masks) has them.
    Physical,
}

impl std::str::FromStr for J2dConvention {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "authors" => Ok(J2dConvention::Authors),
            "physical" => Ok(J2dConvention::Physical),
            other => bail!("{other:?}: expected authors or physical"),
        }
    }
}

/// The 2D joint the authors' training code computes for camera-frame point `p` (x right,
/// y down, z forward), in [`J2dConvention::Authors`].
pub fn authors_j2d(camera: &dyn CameraModel, p: &[f64; 3]) -> Option<[f64; 2]> {
    let (_, h) = camera.image_size();
    camera
        .project(&Vector3::new(p[0], -p[1], p[2]))
        .map(|q| [q.x + 1.0, h as f64 - (q.y + 1.0)])
}

/// What the sequence writer needs besides the ground truth.
pub struct Ee3dSequence<'a> {
    /// The ground truth.
    pub seq: &'a Sequence,
    /// hmdkit's output folder (for the masks).
    pub gt_dir: &'a Path,
    /// The headset trajectory it was made with.
    pub trajectory: &'a [TrajectoryRow],
    /// `M_CE`, head board -> event camera.
    pub t_event_from_head: Isometry3<f64>,
    /// Sensor width, pixels.
    pub width: u32,
    /// Sensor height, pixels.
    pub height: u32,
    /// Offset of the first frame in the allocentric recording.
    pub frame_start_index: i64,
    /// How `ego_j2d` is written, with the event camera for [`J2dConvention::Authors`].
    pub j2d: J2dConvention,
    /// The event camera, needed for [`J2dConvention::Authors`].
    pub camera: Option<&'a dyn CameraModel>,
}

/// Write one sequence folder `out`.
pub fn write_sequence(s: &Ee3dSequence, out: &Path) -> Result<()> {
    ensure!(
        s.seq.frames.len() == s.trajectory.len(),
        "the ground truth has {} frames but the trajectory {}",
        s.seq.frames.len(),
        s.trajectory.len()
    );
    let authors = match (s.j2d, s.camera) {
        (J2dConvention::Authors, Some(c)) => Some(c),
        (J2dConvention::Authors, None) => bail!(
            "ego_j2d in the authors' convention needs the event camera (--camera), or choose \
             --j2d-convention physical"
        ),
        (J2dConvention::Physical, _) => None,
    };
    let w = crate::util::write_atomic;
    w(
        &out.join("event_meta.json"),
        serde_json::json!({"height": s.height, "width": s.width})
            .to_string()
            .as_bytes(),
    )?;
    let nan = f64::NAN;
    let mut frames = Vec::new();
    for (f, row) in s.seq.frames.iter().zip(s.trajectory) {
        let j3d: Vec<f64> = f.j3d.iter().flat_map(|j| j.unwrap_or([nan; 3])).collect();
        // Only joints hmdkit images get a 2D joint, in either convention.
        let j2d: Vec<f64> = f
            .j2d
            .iter()
            .zip(&f.j3d)
            .flat_map(|(px, p)| match (authors, px, p) {
                (Some(c), Some(_), Some(p)) => authors_j2d(c, p).unwrap_or([nan; 2]),
                (None, Some(px), _) => *px,
                _ => [nan; 2],
            })
            .collect();
        let wc = row.t_head_from_world.or_else(|| {
            row.t_event_from_world
                .map(|we| s.t_event_from_head.inverse() * we)
        });
        let g2b = match wc {
            Some(m) => mat4(&m),
            None => Py::Array(vec![4, 4], vec![nan; 16]),
        };
        frames.push(Py::Dict(vec![
            ("ego_j3d".into(), Py::Array(vec![16, 3], j3d)),
            ("ego_j2d".into(), Py::Array(vec![16, 2], j2d)),
            ("global_to_board_space".into(), g2b),
        ]));
        // Keys in joint order (their loaders read the values in key order).
        let valid: Vec<String> = JOINTS
            .iter()
            .zip(&f.valid)
            .map(|(n, v)| format!("{}: {}", serde_json::json!(n), *v as u8))
            .collect();
        w(
            &out.join(format!("valid_joints/{}.json", f.frame)),
            format!("{{{}}}", valid.join(", ")).as_bytes(),
        )?;
        let mask = s.gt_dir.join(format!("masks/{:06}.png", f.frame));
        let img = if mask.is_file() {
            image::open(&mask)
                .map_err(|e| crate::error::FileError::invalid(&mask, "cannot read the mask", e))?
                .to_luma8()
        } else {
            image::GrayImage::new(s.width, s.height)
        };
        let mut jpg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpg, 95)
            .encode_image(&img)
            .context("JPEG encoding failed")?;
        w(
            &out.join(format!(
                "Blender_Segmentation/{}/Segmentation/Image0003.jpg",
                f.frame
            )),
            &jpg,
        )?;
    }
    w(
        &out.join("synced_local_pose_gt.pickle"),
        &pickle(&Py::List(frames)),
    )?;
    w(
        &out.join("synced_pose_gt.pickle"),
        &pickle(&Py::Dict(vec![(
            "frame_start_index".into(),
            Py::Int(s.frame_start_index),
        )])),
    )?;
    w(
        &out.join("marker_to_fisheye_matrix.pickle"),
        &pickle(&Py::Dict(vec![(
            "marker_to_fisheye_matrix".into(),
            mat4(&s.t_event_from_head),
        )])),
    )?;
    Ok(())
}

/// A sequence's name must be one folder inside the dataset root.
pub fn check_sequence_name(name: &str) -> Result<()> {
    ensure!(
        !name.is_empty()
            && !name.contains('/')
            && !name.contains('\\')
            && name != "."
            && name != "..",
        "--name must be a folder name"
    );
    Ok(())
}

/// The split lists of the authors' layout.
pub fn check_split(split: &str) -> Result<()> {
    ensure!(
        ["train", "val", "test"].contains(&split),
        "--split must be train, val or test, not {split:?}"
    );
    Ok(())
}

/// Add `name` to the root's split list (`train`, `val` or `test`), once, keeping it sorted;
/// safe to call from several processes at once.
pub fn add_to_split(root: &Path, split: &str, name: &str) -> Result<()> {
    check_split(split)?;
    // Several jobs (a SLURM array writing one sequence each) may update the lists at once:
    // each read-modify-write holds an exclusive lock on `.split.lock`, so none is lost.
    let lock_path = root.join(".split.lock");
    let lock = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .with_context(|| format!("{}: cannot create", lock_path.display()))?;
    lock.lock()
        .with_context(|| format!("{}: cannot lock", lock_path.display()))?;
    for s in ["train", "val", "test"] {
        let p = root.join(format!("{s}.txt"));
        let mut names: Vec<String> = std::fs::read_to_string(&p)
            .map(|t| {
                t.lines()
                    .filter(|l| !l.trim().is_empty())
                    .map(str::to_string)
                    .collect()
            })
            .unwrap_or_default();
        names.retain(|n| n != name);
        if s == split {
            names.push(name.to_string());
        }
        names.sort();
        let mut text = names.join("\n");
        if !text.is_empty() {
            text.push('\n');
        }
        crate::util::write_atomic(&p, text.as_bytes())?;
    }
    Ok(())
}

/// The camera-frame joints of an EE3D sequence, per frame (metres; `None` where the joint is
/// NaN or `valid_joints/<frame>.json` marks it 0). `path`: the sequence folder or a pickle
/// holding a list of dicts with `ego_j3d` (or `pred_j3d`), or one `N x 16 x 3` array.
pub fn read_poses(
    path: &Path,
) -> std::result::Result<Vec<Vec<Option<[f64; 3]>>>, crate::error::FileError> {
    use crate::error::FileError;
    let (pickle_path, dir) = if path.is_dir() {
        (
            path.join("synced_local_pose_gt.pickle"),
            Some(path.to_path_buf()),
        )
    } else {
        (path.to_path_buf(), path.parent().map(Path::to_path_buf))
    };
    let bytes = crate::error::read_bytes(&pickle_path)?;
    let mut frames = pickle_poses(&bytes).map_err(|e| FileError::malformed(&pickle_path, e))?;
    if let Some(dir) = dir.filter(|d| d.join("valid_joints").is_dir()) {
        for (i, f) in frames.iter_mut().enumerate() {
            let vp = dir.join(format!("valid_joints/{i}.json"));
            let Ok(text) = std::fs::read_to_string(&vp) else {
                continue;
            };
            let valid: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&text)
                .map_err(|e| FileError::invalid(&vp, "not a JSON object", e))?;
            for (j, name) in JOINTS.iter().enumerate() {
                if valid.get(*name).and_then(|v| v.as_i64()) == Some(0) {
                    f[j] = None;
                }
            }
        }
    }
    Ok(frames)
}

/// The frames of a pose pickle's bytes ([`read_poses`]).
fn pickle_poses(bytes: &[u8]) -> Result<Vec<Vec<Option<[f64; 3]>>>> {
    use crate::util::pickle::{Value, unpickle};
    let v = unpickle(bytes).context("not a readable pickle")?;
    let joints = |a: &Value, i: usize| -> Result<Vec<Option<[f64; 3]>>> {
        match a {
            Value::Array(shape, d) if shape[..] == [16, 3] => Ok(d
                .chunks(3)
                .map(|c| c.iter().all(|x| x.is_finite()).then(|| [c[0], c[1], c[2]]))
                .collect()),
            other => anyhow::bail!("frame {i}: expected a 16 x 3 array, found {other:?}"),
        }
    };
    let frames = match &v {
        Value::List(items) => items
            .iter()
            .enumerate()
            .map(
                |(i, f)| match f.get("ego_j3d").or_else(|| f.get("pred_j3d")) {
                    Some(a) => joints(a, i),
                    None => joints(f, i),
                },
            )
            .collect::<Result<Vec<_>>>()?,
        Value::Array(shape, d) if shape.len() == 3 && shape[1..] == [16, 3] => d
            .chunks(48)
            .enumerate()
            .map(|(i, c)| joints(&Value::Array(vec![16, 3], c.to_vec()), i))
            .collect::<Result<Vec<_>>>()?,
        _ => anyhow::bail!("expected a list of frames with ego_j3d (16 x 3)"),
    };
    Ok(frames)
}
