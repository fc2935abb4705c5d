//! One recording to egocentric ground truth, frame by frame: `M_WE` from the trajectory, the
//! body (SMPL parameters through the user's model, and/or 3D keypoints) in the world, then the
//! 16 joints in the camera frame, their pixels, visibility and the body mask.
//!
//! Time alignment ([`Alignment`]): by frame offset, by the mocap frame rate and a time offset, or
//! by a sync file. Frames are processed in parallel in bounded chunks and written
//! one file each, so a run can be resumed and split into shards.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail, ensure};
use nalgebra::Point3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::mask::rasterize_mask;
use super::transform::{Imaged, ego_joints};
use super::visibility::{BodyMesh, BodyParts, serving_parts_of_joints};
use crate::body::easymocap::{read_keypoints3d, read_smpl, read_vertices};
use crate::body::skeleton::{JOINTS, Mapping, smpl24};
use crate::body::smpl::{SmplModel, apply_rh_th};
use crate::camera::Camera;
use crate::extrinsics::trajectory::TrajectoryRow;

/// Everything one sequence needs.
pub struct GtJob {
    /// The event camera.
    pub camera: Camera,
    /// The headset's trajectory in the mocap world.
    pub trajectory: Vec<TrajectoryRow>,
    /// The user's SMPL model and the per-frame `smpl/*.json` files (or `vertices/*.json`
    /// files when `vertices` is set: posed world-frame vertices, the model giving faces,
    /// parts and the joint regressor).
    pub smpl: Option<(Arc<SmplModel>, Vec<PathBuf>)>,
    /// The SMPL files hold posed vertices rather than parameters.
    pub vertices: bool,
    /// Per-frame `keypoints3d/*.json` files and the mapping to the 16 joints.
    pub keypoints: Option<(Vec<PathBuf>, Mapping)>,
    /// Joints from a BVH, CSV or NPY file (one row per mocap frame) and their mapping.
    pub table: Option<(crate::body::joints::JointTable, Mapping)>,
    /// Body parts of the mesh, for visibility by part.
    pub parts: Option<BodyParts>,
    /// How trajectory frames map to mocap frames.
    pub align: Alignment,
    /// The image circle: half the lens's field of view, degrees.
    pub max_off_axis_deg: f64,
    /// Write body masks.
    pub masks: bool,
    /// The person to take from multi-person files (EasyMocap's `id`).
    pub person: Option<i64>,
    /// Frames of the mocap recording (set by [`GtJob::check`]).
    pub mocap_frames: usize,
}

/// Which mocap frame serves each trajectory frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Alignment {
    /// Mocap frame = trajectory frame + offset; the lengths must then match.
    Offset(i64),
    /// Mocap frame = round((time_s + offset_s) * fps), with the trajectory's `time_s`.
    /// By time: frames per second of the mocap, and its offset, seconds.
    Fps {
        /// Mocap frames per second.
        fps: f64,
        /// Added to the trajectory's time, seconds.
        offset_s: f64,
    },
    /// Per trajectory frame index, its mocap frame (a sync file).
    Sync(std::collections::BTreeMap<usize, usize>),
}

impl Alignment {
    /// Read a sync file: CSV `trajectory_frame,mocap_frame` (header line optional).
    pub fn read_sync(path: &Path) -> std::result::Result<Self, crate::error::FileError> {
        Self::read_sync_inner(path).map_err(|e| crate::error::FileError::malformed(path, e))
    }

    fn read_sync_inner(path: &Path) -> Result<Self> {
        let mut map = std::collections::BTreeMap::new();
        for (i, row) in crate::util::csv::read_rows(path)?.iter().enumerate() {
            let line = row.line;
            if i == 0 && row.cells[0].starts_with(|c: char| c.is_alphabetic()) {
                continue;
            }
            let [a, b] = row.cells.as_slice() else {
                anyhow::bail!("line {line}: expected trajectory_frame,mocap_frame");
            };
            let parse = |s: &str| {
                s.parse::<usize>()
                    .with_context(|| format!("line {line}: {s:?} is not a frame index"))
            };
            map.insert(parse(a)?, parse(b)?);
        }
        ensure!(!map.is_empty(), "no frame pairs");
        Ok(Alignment::Sync(map))
    }

    fn mocap_index(&self, k: usize, time_s: f64) -> Option<i64> {
        match self {
            Alignment::Offset(o) => Some(k as i64 + o),
            Alignment::Fps { fps, offset_s } => Some(((time_s + offset_s) * fps).round() as i64),
            Alignment::Sync(m) => m.get(&k).map(|v| *v as i64),
        }
    }
}

/// Ground truth of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameGt {
    /// The frame's index in the trajectory.
    pub frame: usize,
    /// The frame's name (its image or time).
    pub name: String,
    /// The frame's time, seconds.
    pub time_s: f64,
    /// `ok`, or why there is no ground truth (`no_pose`: no `M_WE` for the frame; `no_mocap`: the
    /// alignment gives no mocap frame).
    pub status: String,
    /// The 16 joints in the camera frame (x right, y down, z forward), metres; null if missing.
    pub j3d: Vec<Option<[f64; 3]>>,
    /// Their pixels (u = column, v = row, 0-based) at sensor resolution; null if not imaged.
    pub j2d: Vec<Option<[f64; 2]>>,
    /// How each joint is imaged.
    pub imaged: Vec<Imaged>,
    /// Ray-cast visibility (null without a mesh or a joint).
    pub visible: Vec<Option<bool>>,
    /// Present, inside the image circle and the sensor, and not occluded (when known).
    pub valid: Vec<bool>,
}

impl GtJob {
    /// The mocap frame of trajectory frame `k`, if inside the mocap recording.
    fn mocap_of(&self, k: usize) -> Option<usize> {
        let i = self.align.mocap_index(k, self.trajectory[k].time_s)?;
        (i >= 0 && (i as usize) < self.mocap_frames).then_some(i as usize)
    }

    /// Check the inputs: at least one body source, and lengths that agree (with a frame offset,
    /// the trajectory's too).
    pub fn check(&mut self) -> Result<()> {
        ensure!(
            self.smpl.is_some() || self.keypoints.is_some() || self.table.is_some(),
            "no body input: give SMPL parameters (with a model) or 3D keypoints"
        );
        let n = self.trajectory.len() as i64;
        let offset = match &self.align {
            Alignment::Offset(o) => Some(*o),
            _ => None,
        };
        let mut lengths: Vec<(&str, usize)> = Vec::new();
        let mut check_len = |what: &'static str, m: usize| -> Result<()> {
            if let Some(o) = offset
                && n + o != m as i64
            {
                bail!(
                    "the trajectory has {n} frames but {what} has {m} (offset {o}): the sequences have different lengths; set --offset, --mocap-fps or --sync, or trim them"
                );
            }
            lengths.push((what, m));
            Ok(())
        };
        if let Some((_, f)) = &self.smpl {
            check_len("the SMPL folder", f.len())?;
        }
        if let Some((f, _)) = &self.keypoints {
            check_len("the keypoints3d folder", f.len())?;
        }
        if let Some((t, _)) = &self.table {
            check_len("the joints file", t.frames.len())?;
        }
        if let Some(w) = lengths.windows(2).find(|w| w[0].1 != w[1].1) {
            bail!(
                "{} has {} frames but {} has {}: the sequences have different lengths",
                w[0].0,
                w[0].1,
                w[1].0,
                w[1].1
            );
        }
        if let Alignment::Fps { fps, offset_s } = &self.align {
            ensure!(
                fps.is_finite() && *fps > 0.0 && offset_s.is_finite(),
                "--mocap-fps must be positive"
            );
        }
        self.mocap_frames = lengths.first().map(|l| l.1).unwrap_or(0);
        let served = (0..self.trajectory.len())
            .filter(|&k| self.mocap_of(k).is_some())
            .count();
        ensure!(
            served > 0,
            "no trajectory frame falls inside the {} mocap frames with this alignment",
            self.mocap_frames
        );
        Ok(())
    }

    /// Ground truth (and mask) of trajectory frame `k`.
    pub fn frame(
        &self,
        k: usize,
        mesh: &mut Option<BodyMesh>,
    ) -> Result<(FrameGt, Option<super::mask::Mask>)> {
        let row = &self.trajectory[k];
        let empty = |status: &str| FrameGt {
            frame: row.frame,
            name: row.name.clone(),
            time_s: row.time_s,
            status: status.into(),
            j3d: vec![None; 16],
            j2d: vec![None; 16],
            imaged: vec![Imaged::Missing; 16],
            visible: vec![None; 16],
            valid: vec![false; 16],
        };
        let Some(m_we) = row.t_event_from_world else {
            return Ok((empty("no_pose"), None));
        };
        let Some(mocap) = self.mocap_of(k) else {
            return Ok((empty("no_mocap"), None));
        };
        // The body in the world.
        let posed = match &self.smpl {
            Some((model, files)) if self.vertices => {
                let f = &files[mocap];
                let v = if f.extension().is_some_and(|e| e == "json") {
                    read_vertices(f, self.person)?
                } else {
                    crate::body::mesh_io::read_mesh_vertices(f)?
                };
                if v.len() != model.vertex_count() {
                    bail!(
                        "{}: {} vertices, but the model has {}",
                        f.display(),
                        v.len(),
                        model.vertex_count()
                    );
                }
                let coords: Vec<nalgebra::Vector3<f64>> = v.iter().map(|p| p.coords).collect();
                let joints = model
                    .regress_joints(&coords)
                    .into_iter()
                    .map(Point3::from)
                    .collect();
                Some(crate::body::smpl::Posed {
                    vertices: v,
                    joints,
                })
            }
            Some((model, files)) => {
                let f = &files[mocap];
                let s = read_smpl(f, self.person)?;
                let mut posed = model
                    .forward(&s.pose24()?, &s.betas())
                    .with_context(|| f.display().to_string())?;
                apply_rh_th(&mut posed, &s.rh()?, &s.th()?);
                Some(posed)
            }
            None => None,
        };
        let world: [Option<Point3<f64>>; 16] = match (&self.keypoints, &posed) {
            _ if self.table.is_some() => {
                let (t, mapping) = self.table.as_ref().expect("checked");
                mapping.apply(&t.frames[mocap])?
            }
            (Some((files, mapping)), _) => {
                let f = &files[mocap];
                mapping
                    .apply(&read_keypoints3d(f, self.person)?)
                    .with_context(|| f.display().to_string())?
            }
            (None, Some(p)) => {
                smpl24().apply(&p.joints.iter().map(|j| Some(*j)).collect::<Vec<_>>())?
            }
            (None, None) => unreachable!("checked"),
        };
        let ego = ego_joints(&self.camera, &m_we, &world, self.max_off_axis_deg);
        let mut visible = vec![None; 16];
        let mut mask = None;
        if let Some(p) = &posed {
            let verts: Vec<Point3<f64>> = p.vertices.iter().map(|v| m_we * v).collect();
            let model = &self.smpl.as_ref().expect("posed from SMPL").0;
            match mesh {
                Some(m) => m.set_vertices(&verts)?,
                None => *mesh = Some(BodyMesh::new(&verts, &model.faces)?),
            }
            let mesh = mesh.as_ref().expect("just built");
            let parts = self.parts.as_ref().expect("parts with a model");
            let joints: Vec<(Option<Point3<f64>>, u32)> = ego
                .iter()
                .zip(&serving_parts_of_joints())
                .map(|(e, s)| (e.p_camera, *s))
                .collect();
            visible = mesh.joint_visibility(&verts, parts, &joints);
            if self.masks {
                mask = Some(rasterize_mask(&self.camera, &verts, &model.faces));
            }
        }
        let valid = ego
            .iter()
            .zip(&visible)
            .map(|(e, v)| e.imaged == Imaged::InImage && v.unwrap_or(true))
            .collect();
        Ok((
            FrameGt {
                frame: row.frame,
                name: row.name.clone(),
                time_s: row.time_s,
                status: "ok".into(),
                j3d: ego
                    .iter()
                    .map(|e| e.p_camera.map(|p| [p.x, p.y, p.z]))
                    .collect(),
                j2d: ego.iter().map(|e| e.pixel.map(|p| [p.x, p.y])).collect(),
                imaged: ego.iter().map(|e| e.imaged).collect(),
                visible,
                valid,
            },
            mask,
        ))
    }
}

/// `I/N` of `--shard`: the contiguous frame range of shard `i` of `n` over `len` frames.
pub fn shard_range(i: usize, n: usize, len: usize) -> std::ops::Range<usize> {
    (i * len / n)..((i + 1) * len / n)
}

/// Parse `I/N` (0-based `I < N`).
pub fn parse_shard(s: &str) -> Result<(usize, usize)> {
    let bad = || anyhow::anyhow!("--shard {s:?}: expected I/N with 0 <= I < N, e.g. 0/4");
    let (a, b) = s.split_once('/').ok_or_else(bad)?;
    let (i, n): (usize, usize) = (
        a.trim().parse().map_err(|_| bad())?,
        b.trim().parse().map_err(|_| bad())?,
    );
    ensure!(n >= 1 && i < n, bad());
    Ok((i, n))
}

fn frame_json(dir: &Path, k: usize) -> PathBuf {
    dir.join(format!("frames/{k:06}.json"))
}

fn mask_png(dir: &Path, k: usize) -> PathBuf {
    dir.join(format!("masks/{k:06}.png"))
}

/// Run frames `range` of `job` into `out` (hmdkit format: `frames/NNNNNN.json`,
/// `masks/NNNNNN.png`). With `resume`, frames already written are skipped. Frames are
/// processed in parallel in chunks, so memory stays bounded. Returns (written, skipped).
pub fn run_frames(
    job: &GtJob,
    range: std::ops::Range<usize>,
    out: &Path,
    resume: bool,
    pb: &indicatif::ProgressBar,
) -> Result<(usize, usize)> {
    let all = range.len();
    let todo: Vec<usize> = range
        .filter(|&k| {
            !(resume
                && frame_json(out, k).is_file()
                && (!job.masks || mask_png(out, k).is_file() || job.smpl.is_none()))
        })
        .collect();
    let skipped = all - todo.len();
    pb.inc(skipped as u64);
    for chunk in todo.chunks(256) {
        chunk
            .par_iter()
            .map_init(
                || None,
                |mesh, &k| -> Result<()> {
                    let (gt, mask) = job.frame(k, mesh)?;
                    if let Some(m) = mask {
                        crate::imageio::write_png(&mask_png(out, k), &m.to_image())?;
                    }
                    // The frame file comes last: its presence marks the frame done.
                    crate::util::write_atomic(
                        &frame_json(out, k),
                        serde_json::to_string(&gt)?.as_bytes(),
                    )?;
                    pb.inc(1);
                    Ok(())
                },
            )
            .collect::<Result<Vec<()>>>()?;
    }
    Ok((todo.len(), skipped))
}

/// The sequence file of a finished output: every frame in order, with the joint names.
#[derive(Serialize, Deserialize)]
pub struct Sequence {
    /// Names of the 16 joints.
    pub joints: Vec<String>,
    /// Every frame, in order.
    pub frames: Vec<FrameGt>,
}

impl Sequence {
    /// Parse the text of a `sequence.json`; `what` names it in the error.
    pub fn parse(text: &str, what: &str) -> Result<Self> {
        serde_json::from_str(text).with_context(|| format!("{what}: not an hmdkit sequence.json"))
    }

    /// Read a `sequence.json`.
    pub fn read(path: &Path) -> std::result::Result<Self, crate::error::FileError> {
        let text = crate::error::read_text(path)?;
        serde_json::from_str(&text)
            .map_err(|e| crate::error::FileError::invalid(path, "not an hmdkit sequence.json", e))
    }

    /// The frames' times, microseconds.
    pub fn frame_times_us(&self) -> Vec<i64> {
        self.frames
            .iter()
            .map(|f| (f.time_s * 1e6).round() as i64)
            .collect()
    }
}

/// Join the frames of `shards` (output folders of `--shard` runs, or one full run) into `out`:
/// frames and masks copied, `sequence.json` written with every frame in order. Frames must
/// cover `0..n` exactly once.
pub fn merge(shards: &[PathBuf], out: &Path) -> Result<usize> {
    let mut found: std::collections::BTreeMap<usize, PathBuf> = Default::default();
    for s in shards {
        let dir = s.join("frames");
        let rd = std::fs::read_dir(&dir)
            .with_context(|| format!("{}: no frames/ folder", s.display()))?;
        for e in rd.flatten() {
            let p = e.path();
            let Some(k) = p
                .file_stem()
                .and_then(|x| x.to_str())
                .and_then(|x| x.parse::<usize>().ok())
                .filter(|_| p.extension().is_some_and(|e| e == "json"))
            else {
                continue;
            };
            if let Some(prev) = found.insert(k, s.clone())
                && &prev != s
            {
                bail!(
                    "frame {k} is in both {} and {}",
                    prev.display(),
                    s.display()
                );
            }
        }
    }
    ensure!(!found.is_empty(), "no frames in the shard folders");
    let n = *found.keys().last().expect("not empty") + 1;
    if found.len() != n {
        let missing: Vec<usize> = (0..n).filter(|k| !found.contains_key(k)).take(5).collect();
        bail!(
            "{} of {n} frames are missing, first {missing:?}; run the missing shards (or --resume)",
            n - found.len()
        );
    }
    let mut frames = Vec::with_capacity(n);
    for (k, s) in &found {
        let src = frame_json(s, *k);
        let text = crate::error::read_text(&src)?;
        let f: FrameGt = serde_json::from_str(&text)
            .map_err(|e| crate::error::FileError::invalid(&src, "not an hmdkit frame file", e))?;
        if s.as_path() != out {
            crate::util::write_atomic(&frame_json(out, *k), text.as_bytes())?;
            let m = mask_png(s, *k);
            if m.is_file() {
                let bytes = crate::error::read_bytes(&m)?;
                crate::util::write_atomic(&mask_png(out, *k), &bytes)?;
            }
        }
        frames.push(f);
    }
    let seq = Sequence {
        joints: JOINTS.iter().map(|s| s.to_string()).collect(),
        frames,
    };
    crate::util::write_atomic(
        &out.join("sequence.json"),
        serde_json::to_string(&seq)?.as_bytes(),
    )?;
    Ok(n)
}
