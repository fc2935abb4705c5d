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
    pub t_ns: u64,
    pub parent: &'a str,
    pub child: &'a str,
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

/// Write transforms to an MCAP file (atomically), on the topic `/tf`.
pub fn write_transforms(path: &Path, transforms: &[Transform]) -> Result<()> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let tmp = tempfile::Builder::new()
        .prefix(".hmdkit-")
        .suffix(".part")
        .tempfile_in(dir)
        .with_context(|| format!("{}: cannot create a temporary file", dir.display()))?;
    {
        let file = tmp.as_file().try_clone()?;
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .create(BufWriter::new(file))
            .context("cannot start the MCAP file")?;
        let schema = w.add_schema(
            "foxglove.FrameTransform",
            "jsonschema",
            FRAME_TRANSFORM_SCHEMA.as_bytes(),
        )?;
        let channel = w.add_channel(schema, "/tf", "json", &BTreeMap::new())?;
        for (seq, t) in transforms.iter().enumerate() {
            let data = serde_json::to_vec(&frame_transform_json(t))?;
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: seq as u32,
                log_time: t.t_ns,
                publish_time: t.t_ns,
            };
            w.write_to_known_channel(&header, &data)?;
        }
        w.finish().context("cannot finish the MCAP file")?;
        use std::io::Write as _;
        w.into_inner()
            .flush()
            .with_context(|| format!("{}: write failed", path.display()))?;
    }
    tmp.persist(path)
        .map_err(|e| e.error)
        .with_context(|| format!("{}: cannot rename into place", path.display()))?;
    Ok(())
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
