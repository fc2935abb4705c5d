//! MCAP output with `foxglove.FrameTransform` messages (JSON encoding, JSON Schema), so that
//! trajectories can be watched in Foxglove.

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result};
use nalgebra::Isometry3;

/// JSON Schema of `foxglove.FrameTransform` (the fields Foxglove reads).
const FRAME_TRANSFORM_SCHEMA: &str = r#"{"title":"foxglove.FrameTransform","description":"A transform between two reference frames in 3D space","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}},"parent_frame_id":{"type":"string"},"child_frame_id":{"type":"string"},"translation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"rotation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}"#;

/// One transform: the pose of `child` in `parent` (`T_parent_from_child`) at `t_ns`.
pub struct Transform<'a> {
    /// Time, nanoseconds.
    pub t_ns: u64,
    /// The parent frame's name.
    pub parent: &'a str,
    /// The child frame's name.
    pub child: &'a str,
    /// The child's pose in the parent.
    pub t_parent_from_child: Isometry3<f64>,
}

/// The JSON message of one transform.
pub fn frame_transform_json(t: &Transform) -> serde_json::Value {
    let p = t.t_parent_from_child.translation.vector;
    let q = t.t_parent_from_child.rotation.coords; // (i, j, k, w)
    serde_json::json!({
        "timestamp": {"sec": t.t_ns / 1_000_000_000, "nsec": t.t_ns % 1_000_000_000},
        "parent_frame_id": t.parent,
        "child_frame_id": t.child,
        "translation": {"x": p.x, "y": p.y, "z": p.z},
        "rotation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]},
    })
}

/// An MCAP file being written (JSON-encoded messages with JSON Schemas), renamed into place
/// by [`McapOut::finish`]; dropped unfinished, nothing is left behind.
pub struct McapOut {
    writer: mcap::Writer<BufWriter<std::fs::File>>,
    tmp: tempfile::NamedTempFile,
    path: std::path::PathBuf,
    channels: BTreeMap<String, (u16, u32)>,
}

impl McapOut {
    /// Create `path` (atomically: a temporary file renamed on finish).
    pub fn create(path: &Path) -> Result<Self> {
        let tmp = crate::util::temp_beside(path)?;
        let file = tmp.as_file().try_clone()?;
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .create(BufWriter::new(file))
            .context("cannot start the MCAP file")?;
        Ok(Self {
            writer,
            tmp,
            path: path.to_path_buf(),
            channels: BTreeMap::new(),
        })
    }

    /// Add a topic whose messages follow `schema_name` (JSON Schema text `schema`).
    pub fn channel(&mut self, topic: &str, schema_name: &str, schema: &str) -> Result<()> {
        let sid = self
            .writer
            .add_schema(schema_name, "jsonschema", schema.as_bytes())?;
        let cid = self
            .writer
            .add_channel(sid, topic, "json", &BTreeMap::new())?;
        self.channels.insert(topic.to_string(), (cid, 0));
        Ok(())
    }

    /// Write one message on `topic` at `t_ns`.
    pub fn write(&mut self, topic: &str, t_ns: u64, msg: &serde_json::Value) -> Result<()> {
        let (cid, seq) = self
            .channels
            .get_mut(topic)
            .with_context(|| format!("no MCAP channel {topic}"))?;
        let header = mcap::records::MessageHeader {
            channel_id: *cid,
            sequence: *seq,
            log_time: t_ns,
            publish_time: t_ns,
        };
        *seq += 1;
        self.writer
            .write_to_known_channel(&header, &serde_json::to_vec(msg)?)?;
        Ok(())
    }

    /// Finish the file and rename it into place.
    pub fn finish(mut self) -> Result<()> {
        self.writer
            .finish()
            .context("cannot finish the MCAP file")?;
        use std::io::Write as _;
        self.writer
            .into_inner()
            .flush()
            .with_context(|| format!("{}: write failed", self.path.display()))?;
        self.tmp
            .persist(&self.path)
            .map_err(|e| e.error)
            .with_context(|| format!("{}: cannot rename into place", self.path.display()))?;
        Ok(())
    }
}

/// Write transforms to an MCAP file (atomically), on the topic `/tf`.
pub fn write_transforms(path: &Path, transforms: &[Transform]) -> Result<()> {
    let mut out = McapOut::create(path)?;
    out.channel("/tf", "foxglove.FrameTransform", FRAME_TRANSFORM_SCHEMA)?;
    for t in transforms {
        out.write("/tf", t.t_ns, &frame_transform_json(t))?;
    }
    out.finish()
}

/// Write a headset trajectory as transforms world -> `head_board` and world -> `event_camera`
/// at each posed frame's time.
pub fn write_trajectory(
    path: &Path,
    rows: &[crate::calib::trajectory::TrajectoryRow],
) -> Result<()> {
    let mut tfs = Vec::new();
    for f in rows {
        let (Some(wc), Some(we)) = (f.t_head_from_world, f.t_event_from_world) else {
            continue;
        };
        let t_ns = (f.time_s * 1e9).round() as u64;
        tfs.push(Transform {
            t_ns,
            parent: "world",
            child: "head_board",
            t_parent_from_child: wc.inverse(),
        });
        tfs.push(Transform {
            t_ns,
            parent: "world",
            child: "event_camera",
            t_parent_from_child: we.inverse(),
        });
    }
    write_transforms(path, &tfs)
}

const SCENE_UPDATE_SCHEMA: &str = r#"{"title":"foxglove.SceneUpdate","type":"object","properties":{"deletions":{"type":"array"},"entities":{"type":"array"}}}"#;
const RAW_IMAGE_SCHEMA: &str = r#"{"title":"foxglove.RawImage","type":"object","properties":{"timestamp":{"type":"object"},"frame_id":{"type":"string"},"width":{"type":"integer"},"height":{"type":"integer"},"encoding":{"type":"string"},"step":{"type":"integer"},"data":{"type":"string","contentEncoding":"base64"}}}"#;
const IMAGE_ANNOTATIONS_SCHEMA: &str = r#"{"title":"foxglove.ImageAnnotations","type":"object","properties":{"circles":{"type":"array"},"points":{"type":"array"},"texts":{"type":"array"}}}"#;

fn stamp(t_ns: u64) -> serde_json::Value {
    serde_json::json!({"sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000})
}

fn joint_colour(ok: bool) -> serde_json::Value {
    if ok {
        serde_json::json!({"r": 0.1, "g": 0.9, "b": 0.2, "a": 1.0})
    } else {
        serde_json::json!({"r": 0.9, "g": 0.1, "b": 0.1, "a": 1.0})
    }
}

/// A `foxglove.SceneUpdate` with one skeleton in the `event_camera` frame: a sphere per joint
/// (green when `ok`, red otherwise) and the bones as a line list. Joints in metres.
pub fn skeleton_entity(
    t_ns: u64,
    id: &str,
    joints: &[Option<[f64; 3]>],
    ok: &[bool],
) -> serde_json::Value {
    use crate::body::skeleton::BONE_PARENTS;
    let identity = serde_json::json!({"position": {"x": 0, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}});
    let spheres: Vec<serde_json::Value> = joints
        .iter()
        .zip(ok)
        .filter_map(|(j, v)| {
            let j = (*j)?;
            Some(serde_json::json!({
                "pose": {"position": {"x": j[0], "y": j[1], "z": j[2]}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
                "size": {"x": 0.04, "y": 0.04, "z": 0.04},
                "color": joint_colour(*v),
            }))
        })
        .collect();
    let mut points = Vec::new();
    for (j, p) in BONE_PARENTS.iter().enumerate() {
        if let (Some(p), Some(Some(a))) = (p, joints.get(j))
            && let Some(Some(b)) = joints.get(*p)
        {
            points.push(serde_json::json!({"x": a[0], "y": a[1], "z": a[2]}));
            points.push(serde_json::json!({"x": b[0], "y": b[1], "z": b[2]}));
        }
    }
    let entity = serde_json::json!({
        "timestamp": stamp(t_ns), "frame_id": "event_camera", "id": id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "metadata": [],
        "arrows": [], "cubes": [], "cylinders": [], "triangles": [], "texts": [], "models": [],
        "spheres": spheres,
        "lines": [{"type": 2, "pose": identity, "thickness": 0.01, "scale_invariant": false,
                   "points": points, "color": {"r": 0.8, "g": 0.8, "b": 0.8, "a": 1.0},
                   "colors": [], "indices": []}],
    });
    serde_json::json!({"deletions": [], "entities": [entity]})
}

/// A `foxglove.RawImage` in the `event_camera` frame (rows packed, `data` base64).
pub fn raw_image_json(
    t_ns: u64,
    width: u32,
    height: u32,
    encoding: &str,
    data: &[u8],
) -> serde_json::Value {
    use base64::Engine as _;
    let step = data.len() as u32 / height.max(1);
    serde_json::json!({
        "timestamp": stamp(t_ns), "frame_id": "event_camera", "width": width, "height": height,
        "encoding": encoding, "step": step,
        "data": base64::engine::general_purpose::STANDARD.encode(data),
    })
}

/// Write a ground-truth sequence for Foxglove: `/ego/skeleton` (`foxglove.SceneUpdate` in the
/// `event_camera` frame: a sphere per joint, green when valid, red when occluded or outside
/// the image, and the bones as a line list), `/ego/joints2d` (`foxglove.ImageAnnotations`) and
/// `/ego/mask` (`foxglove.RawImage`, mono8) from `gt_dir/masks`.
pub fn write_ground_truth(
    path: &Path,
    seq: &crate::gt::sequence::Sequence,
    gt_dir: &Path,
) -> Result<()> {
    let mut out = McapOut::create(path)?;
    out.channel("/ego/skeleton", "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA)?;
    out.channel(
        "/ego/joints2d",
        "foxglove.ImageAnnotations",
        IMAGE_ANNOTATIONS_SCHEMA,
    )?;
    out.channel("/ego/mask", "foxglove.RawImage", RAW_IMAGE_SCHEMA)?;
    for f in &seq.frames {
        let t_ns = (f.time_s * 1e9).round().max(0.0) as u64;
        let ts = stamp(t_ns);
        let entity = skeleton_entity(t_ns, "ego_skeleton", &f.j3d, &f.valid);
        out.write("/ego/skeleton", t_ns, &entity)?;
        let pts: Vec<serde_json::Value> = f
            .j2d
            .iter()
            .flatten()
            .map(|p| serde_json::json!({"x": p[0], "y": p[1]}))
            .collect();
        out.write(
            "/ego/joints2d",
            t_ns,
            &serde_json::json!({"circles": [], "texts": [], "points": [{
                "timestamp": ts, "type": 1, "points": pts, "outline_color": joint_colour(true),
                "outline_colors": [], "fill_color": joint_colour(true), "thickness": 4.0}]}),
        )?;
        let mask = gt_dir.join(format!("masks/{:06}.png", f.frame));
        if mask.is_file() {
            let img = crate::imageio::read_gray(&mask)?;
            out.write(
                "/ego/mask",
                t_ns,
                &raw_image_json(t_ns, img.width, img.height, "mono8", &img.data),
            )?;
        }
    }
    out.finish()
}

/// MCAP output of `hmdkit run`: `/pose/skeleton` (`foxglove.SceneUpdate`), `/pose/lnes`
/// (`foxglove.RawImage`, rgb8: ON red, OFF blue) and `/tf` (world -> `event_camera`, a fixed
/// transform that shows the camera frame with z up).
pub struct PoseMcap {
    out: McapOut,
}

impl PoseMcap {
    /// Create `path` (atomically: a temporary file renamed on finish).
    pub fn create(path: &Path) -> Result<Self> {
        let mut out = McapOut::create(path)?;
        out.channel(
            "/pose/skeleton",
            "foxglove.SceneUpdate",
            SCENE_UPDATE_SCHEMA,
        )?;
        out.channel("/pose/lnes", "foxglove.RawImage", RAW_IMAGE_SCHEMA)?;
        out.channel("/tf", "foxglove.FrameTransform", FRAME_TRANSFORM_SCHEMA)?;
        Ok(Self { out })
    }

    /// Write one pose (16 joints, metres) and its LNES frame (`2 x h x w`).
    pub fn write(
        &mut self,
        t_ns: u64,
        j3d: &[[f64; 3]],
        lnes: &[f32],
        w: u32,
        h: u32,
    ) -> Result<()> {
        let joints: Vec<Option<[f64; 3]>> = j3d.iter().map(|j| Some(*j)).collect();
        let ok = vec![true; joints.len()];
        self.out.write(
            "/pose/skeleton",
            t_ns,
            &skeleton_entity(t_ns, "pose", &joints, &ok),
        )?;
        let n = (w * h) as usize;
        let mut rgb = vec![0u8; 3 * n];
        for i in 0..n.min(lnes.len() / 2) {
            rgb[3 * i] = (lnes[n + i].clamp(0.0, 1.0) * 255.0).round() as u8;
            rgb[3 * i + 2] = (lnes[i].clamp(0.0, 1.0) * 255.0).round() as u8;
        }
        self.out.write(
            "/pose/lnes",
            t_ns,
            &raw_image_json(t_ns, w, h, "rgb8", &rgb),
        )?;
        // Camera frame (x right, y down, z forward) seen from a z-up world: x_w = x_c,
        // y_w = z_c, z_w = -y_c.
        let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0,
        ));
        let tf = Transform {
            t_ns,
            parent: "world",
            child: "event_camera",
            t_parent_from_child: Isometry3::from_parts(
                nalgebra::Translation3::new(0.0, 0.0, 1.6),
                nalgebra::UnitQuaternion::from_rotation_matrix(&r),
            ),
        };
        self.out.write("/tf", t_ns, &frame_transform_json(&tf))?;
        Ok(())
    }

    /// Write the summary and rename the file into place.
    pub fn finish(self) -> Result<()> {
        self.out.finish()
    }
}
