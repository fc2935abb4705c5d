//! The authors' EE3D dataset layout (EventEgo3D++ loaders), written from hmdkit's ground truth:
//! per sequence `event_meta.json`, `synced_local_pose_gt.pickle`, `synced_pose_gt.pickle`,
//! `marker_to_fisheye_matrix.pickle`, `valid_joints/<frame>.json`,
//! `Blender_Segmentation/<frame>/Segmentation/Image0003.jpg`; at the root the split lists.
//! `<frame>` is the frame index without padding. Pickles are protocol 3 and hold numpy arrays
//! (built by `numpy.array(numpy.ndarray(shape, '<f8', bytes))`, so they are writable).

use std::path::Path;

use anyhow::{Context, Result, ensure};
use nalgebra::Isometry3;

use super::sequence::Sequence;
use crate::body::skeleton::JOINTS;
use crate::calib::trajectory::TrajectoryRow;
use crate::synth::board::iso_to_rows;

/// A Python value for the pickle encoder.
pub enum Py {
    Int(i64),
    Str(String),
    List(Vec<Py>),
    Dict(Vec<(String, Py)>),
    /// A float64 numpy array in C order.
    Array(Vec<usize>, Vec<f64>),
}

/// Encode `v` as a protocol-3 pickle.
pub fn pickle(v: &Py) -> Vec<u8> {
    let mut out = vec![0x80, 3];
    encode(v, &mut out);
    out.push(b'.');
    out
}

fn str_op(s: &str, out: &mut Vec<u8>) {
    out.push(b'X');
    out.extend((s.len() as u32).to_le_bytes());
    out.extend(s.as_bytes());
}

fn int_op(i: i64, out: &mut Vec<u8>) {
    if let Ok(i) = i32::try_from(i) {
        out.push(b'J');
        out.extend(i.to_le_bytes());
    } else {
        // LONG1: little-endian two's complement.
        out.push(0x8a);
        out.push(8);
        out.extend(i.to_le_bytes());
    }
}

fn encode(v: &Py, out: &mut Vec<u8>) {
    match v {
        Py::Int(i) => int_op(*i, out),
        Py::Str(s) => str_op(s, out),
        Py::List(items) => {
            out.push(b']');
            if !items.is_empty() {
                out.push(b'(');
                for x in items {
                    encode(x, out);
                }
                out.push(b'e');
            }
        }
        Py::Dict(items) => {
            out.push(b'}');
            if !items.is_empty() {
                out.push(b'(');
                for (k, x) in items {
                    str_op(k, out);
                    encode(x, out);
                }
                out.push(b'u');
            }
        }
        Py::Array(shape, data) => {
            out.extend(b"cnumpy\narray\n");
            out.extend(b"cnumpy\nndarray\n");
            out.push(b'(');
            out.push(b'(');
            for s in shape {
                int_op(*s as i64, out);
            }
            out.push(b't');
            str_op("<f8", out);
            out.push(b'B'); // BINBYTES
            out.extend(((data.len() * 8) as u32).to_le_bytes());
            for x in data {
                out.extend(x.to_le_bytes());
            }
            out.push(b't');
            out.push(b'R'); // numpy.ndarray(shape, '<f8', buffer)
            out.push(0x85); // TUPLE1
            out.push(b'R'); // numpy.array(...): a writable copy
        }
    }
}

fn mat4(m: &Isometry3<f64>) -> Py {
    Py::Array(
        vec![4, 4],
        iso_to_rows(m).iter().flatten().copied().collect(),
    )
}

/// What the sequence writer needs besides the ground truth.
pub struct Ee3dSequence<'a> {
    pub seq: &'a Sequence,
    /// hmdkit's output folder (for the masks).
    pub gt_dir: &'a Path,
    pub trajectory: &'a [TrajectoryRow],
    /// `M_CE`, head board -> event camera.
    pub t_event_from_head: Isometry3<f64>,
    pub width: u32,
    pub height: u32,
    /// Offset of the first frame in the allocentric recording.
    pub frame_start_index: i64,
}

/// Write one sequence folder `out`.
pub fn write_sequence(s: &Ee3dSequence, out: &Path) -> Result<()> {
    ensure!(
        s.seq.frames.len() == s.trajectory.len(),
        "the ground truth has {} frames but the trajectory {}",
        s.seq.frames.len(),
        s.trajectory.len()
    );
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
        let j2d: Vec<f64> = f.j2d.iter().flat_map(|j| j.unwrap_or([nan; 2])).collect();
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
                .with_context(|| format!("{}: cannot read the mask", mask.display()))?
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

/// Add `name` to the root's split list (`train`, `val` or `test`), once, keeping it sorted.
pub fn add_to_split(root: &Path, split: &str, name: &str) -> Result<()> {
    ensure!(
        ["train", "val", "test"].contains(&split),
        "--split must be train, val or test, not {split:?}"
    );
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
