//! The MCAP files hmdkit writes for Foxglove (`run --mcap`, `track --mcap`, `gt mcap`): the
//! foxglove SDK's message types, protobuf-encoded with the schemas the SDK carries
//! ([`super::messages`]), images as raw bytes, uncompressed (any reader opens them).

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result};
use foxglove::Encode;
use foxglove::messages::{FrameTransform, ImageAnnotations, RawImage, SceneUpdate};
use nalgebra::Isometry3;

use super::messages;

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

/// An MCAP file being written (typed Foxglove messages), renamed into place by
/// [`McapOut::finish`]; dropped unfinished, nothing is left behind.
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

    /// Add a topic of messages of type `T` (its schema and encoding from the SDK).
    pub fn channel<T: Encode>(&mut self, topic: &str) -> Result<()> {
        let schema = T::get_schema().with_context(|| format!("{topic}: no schema"))?;
        let sid = self
            .writer
            .add_schema(&schema.name, &schema.encoding, &schema.data)?;
        let cid =
            self.writer
                .add_channel(sid, topic, &T::get_message_encoding(), &BTreeMap::new())?;
        self.channels.insert(topic.to_string(), (cid, 0));
        Ok(())
    }

    /// Write one message on `topic` at `t_ns`.
    pub fn write<T: Encode>(&mut self, topic: &str, t_ns: u64, msg: &T) -> Result<()> {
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
        let mut data = Vec::new();
        msg.encode(&mut data)
            .map_err(|e| anyhow::anyhow!("{topic}: cannot encode: {e}"))?;
        self.writer.write_to_known_channel(&header, &data)?;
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
    out.channel::<FrameTransform>("/tf")?;
    for t in transforms {
        let msg = messages::frame_transform(t.t_ns, t.parent, t.child, &t.t_parent_from_child);
        out.write("/tf", t.t_ns, &msg)?;
    }
    out.finish()
}

/// Write a headset trajectory as transforms world -> `head_board` and world -> `event_camera`
/// at each posed frame's time.
pub fn write_trajectory(
    path: &Path,
    rows: &[crate::extrinsics::trajectory::TrajectoryRow],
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
    out.channel::<SceneUpdate>("/ego/skeleton")?;
    out.channel::<ImageAnnotations>("/ego/joints2d")?;
    out.channel::<RawImage>("/ego/mask")?;
    for f in &seq.frames {
        let t_ns = (f.time_s * 1e9).round().max(0.0) as u64;
        let scene = messages::skeleton(t_ns, "ego_skeleton", &f.j3d, &f.valid);
        out.write("/ego/skeleton", t_ns, &scene)?;
        let points = messages::points_2d(t_ns, f.j2d.iter().flatten().copied());
        out.write("/ego/joints2d", t_ns, &points)?;
        let mask = gt_dir.join(format!("masks/{:06}.png", f.frame));
        if mask.is_file() {
            let img = crate::imageio::read_gray(&mask)?;
            let msg = messages::raw_image(t_ns, img.width, img.height, "mono8", img.data);
            out.write("/ego/mask", t_ns, &msg)?;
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
        out.channel::<SceneUpdate>("/pose/skeleton")?;
        out.channel::<RawImage>("/pose/lnes")?;
        out.channel::<FrameTransform>("/tf")?;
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
        let scene = messages::skeleton(t_ns, "pose", &joints, &ok);
        self.out.write("/pose/skeleton", t_ns, &scene)?;
        let image = messages::lnes_image(t_ns, lnes, w, h);
        self.out.write("/pose/lnes", t_ns, &image)?;
        // Camera frame (x right, y down, z forward) seen from a z-up world: x_w = x_c,
        // y_w = z_c, z_w = -y_c.
        let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0,
        ));
        let t_world_from_camera = Isometry3::from_parts(
            nalgebra::Translation3::new(0.0, 0.0, 1.6),
            nalgebra::UnitQuaternion::from_rotation_matrix(&r),
        );
        let tf = messages::frame_transform(t_ns, "world", "event_camera", &t_world_from_camera);
        self.out.write("/tf", t_ns, &tf)?;
        Ok(())
    }

    /// Write the summary and rename the file into place.
    pub fn finish(self) -> Result<()> {
        self.out.finish()
    }
}
