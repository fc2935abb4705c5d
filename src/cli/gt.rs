use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result, bail};

use crate::body::easymocap::frame_files;
use crate::body::skeleton::{body25, smpl24};
use crate::body::smpl::SmplModel;
use crate::camera::formats::read_camera;
use crate::extrinsics::trajectory::read_trajectory;
use crate::gt::sequence::{GtJob, merge, parse_shard, run_frames, shard_range};
use crate::gt::visibility::BodyParts;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Egocentric ground truth of one recording: joints, 2D joints, visibility, masks.
    #[command(
        after_help = "Example:\n  hmdkit gt run --trajectory trajectory.csv --camera event.yaml \\\n      --smpl-model SMPL_NEUTRAL.npz --smpl mocap/smpl --out gt/seq01\n  sbatch --array=0-15 --wrap 'hmdkit gt run ... --shard $SLURM_ARRAY_TASK_ID/16 --out gt/seq01'\n  hmdkit gt merge --out gt/seq01 gt/seq01\n\n\
Trajectory frame k takes mocap frame k + --offset (files sorted by name), or the mocap frame \
at its time with --mocap-fps, or the one a --sync file names. Writes \
frames/NNNNNN.json per frame (j3d in the camera frame, m; j2d in pixels; imaged; visible; \
valid) and masks/NNNNNN.png, then sequence.json with every frame (a --shard run leaves that \
to `gt merge`). --resume skips frames already written. The SMPL model file is your own."
    )]
    Run(Box<RunArgs>),
    /// Join the output folders of --shard runs into one sequence (deterministic).
    #[command(
        after_help = "Example:\n  hmdkit gt merge --out gt/seq01 shard0/ shard1/ shard2/\n\n\
Copies frames and masks into --out (which may be one of the shards) and writes sequence.json \
with every frame in order. Frames missing or present in two shards are errors."
    )]
    Merge {
        /// The merged ground-truth folder.
        #[arg(long)]
        out: PathBuf,
        /// The shards' output folders (`gt run --shard I/N --out ...`).
        #[arg(required = true)]
        shards: Vec<PathBuf>,
        #[command(flatten)]
        json: super::JsonSummary,
    },
    /// Write a finished sequence as MCAP for Foxglove: skeleton, 2D joints, masks.
    #[command(
        after_help = "Example:\n  hmdkit gt mcap --gt gt/seq01 -o seq01.mcap\n\n\
Topics: /ego/skeleton (foxglove.SceneUpdate in frame event_camera: joints green when valid, red \
otherwise, bones as lines), /ego/joints2d (foxglove.ImageAnnotations), /ego/mask \
(foxglove.RawImage, mono8, raw bytes). Protobuf with the foxglove SDK's schemas; stamped time_s."
    )]
    Mcap {
        /// hmdkit's ground truth folder (with sequence.json).
        #[arg(long)]
        gt: PathBuf,
        /// The MCAP file to write.
        #[arg(short, long)]
        out: PathBuf,
        #[command(flatten)]
        json: super::JsonSummary,
    },
    /// Write a finished sequence in the authors' EE3D layout (their loaders read it unchanged).
    #[command(
        after_help = "Example:\n  hmdkit gt ee3d --gt gt/seq01 --trajectory trajectory.csv --hmd hmd.yaml \\\n      --camera cam.yaml --out EE3D-S/ --name seq01 --split train\n\n\
Writes EE3D-S/seq01/: event_meta.json, synced_local_pose_gt.pickle (per frame ego_j3d 16x3 m in \
the camera frame x right, y down, z forward; ego_j2d 16x2 px as the authors' training code \
projects the joints, unless --j2d-convention physical; global_to_board_space = M_WC), synced_pose_gt.pickle, \
marker_to_fisheye_matrix.pickle (M_CE), valid_joints/<frame>.json, \
Blender_Segmentation/<frame>/Segmentation/Image0003.jpg; and adds seq01 to EE3D-S/train.txt. \
M_CE comes from --hmd, or from the trajectory (M_WE M_WC^-1). With --events, also events.h5 \
(dataset `event`: x, y, t us, p, frame_index; see `hmdkit events convert --help` for the frame \
rule)."
    )]
    Ee3d {
        /// hmdkit's ground truth folder (with sequence.json).
        #[arg(long)]
        gt: PathBuf,
        /// The headset trajectory the ground truth was made with (`hmdkit track`).
        #[arg(long)]
        trajectory: PathBuf,
        /// hmd.yaml from `hmdkit handeye` (M_CE).
        #[arg(long)]
        hmd: Option<PathBuf>,
        #[command(flatten)]
        place: super::Ee3dPlace,
        /// Index of the first frame in the allocentric RGB recording.
        #[arg(long, default_value_t = 0)]
        frame_start_index: i64,
        /// The sequence's event recording (any format `hmdkit events info` reads): written as
        /// events.h5 with each event's ground-truth frame index.
        #[arg(long)]
        events: Option<PathBuf>,
        /// The event camera (any format `hmdkit camera convert` reads): needed for ego_j2d in
        /// the authors' convention.
        #[arg(long)]
        camera: Option<PathBuf>,
        /// ego_j2d as the authors' training code projects (`authors`: their loss is zero on
        /// a perfect prediction; needs --camera) or hmdkit's pixels (`physical`).
        #[arg(long, default_value = "authors")]
        j2d_convention: crate::gt::ee3d::J2dConvention,
        #[command(flatten)]
        json: super::JsonSummary,
    },
}

#[derive(clap::Args)]
pub struct RunArgs {
    /// Headset trajectory from `hmdkit track` (CSV or JSON; M_WE per frame).
    #[arg(long)]
    trajectory: PathBuf,
    /// The event camera (any format `hmdkit camera convert` reads).
    #[arg(long)]
    camera: PathBuf,
    /// Your SMPL model as .npz (v_template, shapedirs, posedirs, J_regressor, weights,
    /// kintree_table, f).
    #[arg(long)]
    smpl_model: Option<PathBuf>,
    /// EasyMocap smpl/ folder (one JSON per frame: Rh, Th, poses, shapes).
    #[arg(long)]
    smpl: Option<PathBuf>,
    /// Vertex sequence folder (posed world-frame vertices per frame: EasyMocap vertices JSON,
    /// OBJ or PLY) instead of --smpl;
    /// --smpl-model then gives faces, parts and the joint regressor.
    #[arg(long, conflicts_with = "smpl")]
    vertices: Option<PathBuf>,
    /// EasyMocap keypoints3d/ folder; the joints then come from it (BODY25 or SMPL-24,
    /// detected by the joint count).
    #[arg(long)]
    keypoints3d: Option<PathBuf>,
    /// World joints from a BVH (e.g. Captury), CSV or NPY file instead (one frame per mocap
    /// frame); see --mapping, --joints-scale, --joints-y-up.
    #[arg(long, conflicts_with = "keypoints3d")]
    joints: Option<PathBuf>,
    /// Mapping of the source joints to the 16 (JSON joint -> source name or index, or a list to
    /// average). Default for 24 or 25 source joints: SMPL-24 or BODY25.
    #[arg(long)]
    mapping: Option<PathBuf>,
    /// Scale of --joints coordinates to metres (0.001 for millimetres, as Captury exports).
    #[arg(long, default_value_t = 1.0)]
    joints_scale: f64,
    /// --joints are y-up (Captury): turned to the z-up world.
    #[arg(long)]
    joints_y_up: bool,
    /// Part segmentation (JSON part -> vertex list); default: argmax of the skinning weights.
    #[arg(long)]
    segmentation: Option<PathBuf>,
    /// Person id in multi-person files (default: the first).
    #[arg(long)]
    person: Option<i64>,
    /// Mocap frame = trajectory frame + offset (the lengths must then agree).
    #[arg(long, default_value_t = 0, allow_hyphen_values = true, conflicts_with_all = ["mocap_fps", "sync"])]
    offset: i64,
    /// Align by time instead: mocap frame = round((time_s + --time-offset) * fps), with the
    /// trajectory's time_s.
    #[arg(long, conflicts_with = "sync")]
    mocap_fps: Option<f64>,
    /// Seconds added to the trajectory's time_s before --mocap-fps.
    #[arg(
        long,
        default_value_t = 0.0,
        requires = "mocap_fps",
        allow_hyphen_values = true
    )]
    time_offset: f64,
    /// Sync file: CSV trajectory_frame,mocap_frame.
    #[arg(long)]
    sync: Option<PathBuf>,
    /// Lens field of view, degrees (joints further off-axis than half of it are outside the
    /// image circle).
    #[arg(long, default_value_t = 190.0)]
    fov: f64,
    /// No body masks.
    #[arg(long)]
    no_masks: bool,
    /// Run shard I of N (0-based): a contiguous range of frames.
    #[arg(long)]
    shard: Option<String>,
    /// Skip frames already written.
    #[arg(long)]
    resume: bool,
    /// Output folder: sequence.json, frames/, masks/.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    json: super::JsonSummary,
}

pub fn run(c: Command, quiet: bool) -> Result<()> {
    match c {
        Command::Merge { out, shards, json } => {
            let n = merge(&shards, &out)?;
            let seq = out.join("sequence.json");
            json.print(
                serde_json::json!({"frames": n, "sequence": seq.display().to_string()}),
                || format!("{n} frames -> {}", seq.display()),
            )
        }
        Command::Run(a) => run_sequence(*a, quiet),
        Command::Mcap { gt, out, json } => {
            let seq = read_sequence(&gt)?;
            crate::export::mcap::write_ground_truth(&out, &seq, &gt)?;
            let n = seq.frames.len();
            json.print(
                serde_json::json!({"frames": n, "mcap": out.display().to_string()}),
                || format!("{n} frames -> {}", out.display()),
            )
        }
        Command::Ee3d {
            gt,
            trajectory,
            hmd,
            place: super::Ee3dPlace { out, name, split },
            frame_start_index,
            events,
            camera,
            j2d_convention,
            json,
        } => {
            let seq = read_sequence(&gt)?;
            let camera = camera.map(|p| read_camera(&p, None)).transpose()?;
            let rows = read_trajectory(&trajectory)?;
            let ce = match &hmd {
                Some(h) => crate::extrinsics::handeye::read_hmd(h)?,
                None => match rows
                    .iter()
                    .find_map(|r| Some(r.t_event_from_world? * r.t_head_from_world?.inverse()))
                {
                    Some(ce) => ce,
                    None => bail!(
                        "{}: no frame has both M_WE and M_WC; give --hmd",
                        trajectory.display()
                    ),
                },
            };
            crate::gt::ee3d::check_sequence_name(&name)?;
            let (width, height) = first_mask_size(&gt).unwrap_or((640, 480));
            crate::gt::ee3d::write_sequence(
                &crate::gt::ee3d::Ee3dSequence {
                    seq: &seq,
                    gt_dir: &gt,
                    trajectory: &rows,
                    t_event_from_head: ce,
                    width,
                    height,
                    frame_start_index,
                    j2d: j2d_convention,
                    camera: camera.as_ref().map(|c| c.0.model()),
                },
                &out.join(&name),
            )?;
            let converted = match &events {
                Some(ev) => {
                    let times = seq.frame_times_us();
                    Some(crate::events::convert::convert(
                        ev,
                        &out.join(&name).join("events.h5"),
                        (width, height),
                        Some(&times),
                    )?)
                }
                None => None,
            };
            crate::gt::ee3d::add_to_split(&out, &split, &name)?;
            let dir = out.join(&name);
            let n = seq.frames.len();
            let value = serde_json::json!({
                "frames": n,
                "sequence": dir.display().to_string(),
                "split": split,
                "events": converted.as_ref().map(|r| serde_json::json!({
                    "written": r.written,
                    "after_last_frame": r.after_last_frame,
                    "out_of_sensor": r.out_of_sensor,
                })),
            });
            json.print(value, || {
                let events = converted.as_ref().map(|r| {
                    format!(
                        "{} events -> events.h5 ({} after the last frame, {} outside the sensor)\n",
                        r.written, r.after_last_frame, r.out_of_sensor
                    )
                });
                format!(
                    "{}{n} frames -> {} ({split})",
                    events.unwrap_or_default(),
                    dir.display()
                )
            })
        }
    }
}

fn run_sequence(a: RunArgs, quiet: bool) -> Result<()> {
    let camera = read_camera(&a.camera, None)?.0;
    let trajectory = read_trajectory(&a.trajectory)?;
    let smpl = match (&a.smpl_model, &a.smpl, &a.vertices) {
        (Some(m), Some(d), None) => Some((Arc::new(SmplModel::load(m)?), frame_files(d)?)),
        (Some(m), None, Some(d)) => Some((
            Arc::new(SmplModel::load(m)?),
            crate::body::easymocap::frame_files_with(d, &["json", "obj", "ply"])?,
        )),
        (None, None, None) => None,
        _ => bail!("--smpl-model goes with --smpl or --vertices"),
    };
    let keypoints = match &a.keypoints3d {
        Some(d) => {
            let files = frame_files(d)?;
            let n = crate::body::easymocap::read_keypoints3d(&files[0], a.person)?.len();
            let mapping = match n {
                25 => body25(),
                24 => smpl24(),
                n => bail!(
                    "{}: {n} keypoints per person; BODY25 (25) and SMPL-24 (24) are supported",
                    files[0].display()
                ),
            };
            Some((files, mapping))
        }
        None => None,
    };
    let table = match &a.joints {
        Some(p) => {
            let t = crate::body::joints::read_joints(
                p,
                crate::body::joints::Units {
                    scale: a.joints_scale,
                    y_up: a.joints_y_up,
                },
            )?;
            let mapping = match (&a.mapping, t.names.len()) {
                (Some(m), _) => crate::body::joints::load_mapping(m, &t.names)?,
                (None, 24) => smpl24(),
                (None, 25) => body25(),
                (None, n) => bail!(
                    "{}: {n} source joints; give --mapping (a JSON of the 16 joints)",
                    p.display()
                ),
            };
            Some((t, mapping))
        }
        None => None,
    };
    let parts = match (&smpl, &a.segmentation) {
        (Some((m, _)), Some(seg)) => Some(BodyParts::from_segmentation(seg, m.vertex_count())?),
        (Some((m, _)), None) => Some(BodyParts::from_weights(m)),
        (None, _) => None,
    };
    let mut job = GtJob {
        camera,
        trajectory,
        smpl,
        vertices: a.vertices.is_some(),
        keypoints,
        table,
        parts,
        align: match (&a.sync, a.mocap_fps) {
            (Some(p), _) => crate::gt::sequence::Alignment::read_sync(p)?,
            (None, Some(fps)) => crate::gt::sequence::Alignment::Fps {
                fps,
                offset_s: a.time_offset,
            },
            (None, None) => crate::gt::sequence::Alignment::Offset(a.offset),
        },
        mocap_frames: 0,
        max_off_axis_deg: a.fov / 2.0,
        masks: !a.no_masks,
        person: a.person,
    };
    job.check()?;
    let n = job.trajectory.len();
    let (range, sharded) = match &a.shard {
        Some(s) => {
            let (i, k) = parse_shard(s)?;
            (shard_range(i, k, n), true)
        }
        None => (0..n, false),
    };
    let pb = crate::util::progress(range.len() as u64, "ground truth", quiet);
    let t = std::time::Instant::now();
    let (written, skipped) = run_frames(&job, range.clone(), &a.out, a.resume, &pb)?;
    pb.finish_and_clear();
    let rate = written as f64 / t.elapsed().as_secs_f64().max(1e-9);
    let sequence = (!sharded).then(|| a.out.join("sequence.json"));
    if !sharded {
        merge(std::slice::from_ref(&a.out), &a.out)?;
    }
    let value = serde_json::json!({
        "frames": {"start": range.start, "end": range.end, "of": n},
        "written": written,
        "already_there": skipped,
        "frames_per_s": rate,
        "out": a.out.display().to_string(),
        "sequence": sequence.as_ref().map(|p| p.display().to_string()),
    });
    a.json.print(value, || {
        let done = format!(
            "frames {}..{} of {n}: {written} written, {skipped} already there, {rate:.1} frames/s -> {}",
            range.start,
            range.end,
            a.out.display()
        );
        match &sequence {
            Some(p) => format!("{done}\nwrote {}", p.display()),
            None => done,
        }
    })
}

/// Size of the first mask of a ground truth folder.
fn first_mask_size(gt: &std::path::Path) -> Option<(u32, u32)> {
    let mut masks: Vec<PathBuf> = std::fs::read_dir(gt.join("masks"))
        .ok()?
        .flatten()
        .map(|e| e.path())
        .collect();
    masks.sort();
    image::image_dimensions(masks.first()?).ok()
}

/// `sequence.json` of a finished ground-truth folder.
fn read_sequence(gt: &std::path::Path) -> Result<crate::gt::sequence::Sequence> {
    let text = std::fs::read_to_string(gt.join("sequence.json")).with_context(|| {
        format!(
            "{}: no sequence.json (run hmdkit gt run / merge first)",
            gt.display()
        )
    })?;
    crate::gt::sequence::Sequence::parse(&text, &gt.display().to_string())
}
