use std::path::PathBuf;

use anyhow::{Context, Result};

use crate::camera::formats::read_camera;
use crate::synth::events::SlideOptions;
use crate::synth::raw::RawOptions;
use crate::synth::{
    BoardSetOptions, BoardSetTruth, RenderOptions, poses_of_truth, write_board_set,
};
use crate::target::Target;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Render a calibration target through a camera model, with the truth.
    #[command(
        after_help = "Examples:\n  hmdkit synth board --camera fixtures/cameras/eventego3d-intrinsics.json \\\n      --target calib_targets/fisheye2-6x8-117mm.yaml --count 40 --out synth/\n  hmdkit synth board ... --close-ups 8   # and 8 close-ups partly outside the image\n  hmdkit synth board ... --from-events   # frames reconstructed from simulated slides\n  hmdkit synth board ... --from-events --raw synth/session.aedat4   # the raw event stream\n\n\
Writes frame_NNNN.png, camera.yaml (the true camera) and truth.json (board poses \
T_camera_from_board, corner pixels, visibility)."
    )]
    Board(BoardArgs),
    /// Render a synthetic capture studio for the extrinsics, with the truth.
    #[command(
        after_help = "Example:\n  hmdkit synth studio --camera fixtures/cameras/eventego3d-intrinsics.json --out studio/\n  hmdkit handeye --event-camera studio/handeye/event.yaml --event-images studio/handeye/ev \\\n      --rgb-camera studio/handeye/rgb.yaml --rgb-images studio/handeye/rgb \\\n      --floor-target studio/handeye/floor.yaml --head-target studio/handeye/head.yaml -o studio/hmd.yaml\n  hmdkit track --rig studio/capture --target studio/handeye/head.yaml --hmd studio/hmd.yaml -o traj.csv\n\n\
Writes handeye/ (ev/evN.png of the floor board seen by the headset, rgb/rgbN.png of both boards \
from an external camera, event.yaml, rgb.yaml, floor.yaml, head.yaml, truth.yaml with \
T_event_from_head) and capture/ (a rig in EasyMocap layout: intri.yml, extri.yml, \
images/<camera>/NNNNNN.png or videos/<camera>.avi, and truth.csv, the true trajectory in \
hmdkit track's format)."
    )]
    Studio(StudioArgs),
    /// Render a synthetic egocentric event sequence (EE3D-S) through a calibrated headset camera.
    #[command(
        after_help = "Examples:\n  hmdkit synth egocentric --camera fixtures/cameras/eventego3d-intrinsics.json \\\n      --motion procedural:squat --seconds 4 --out EE3D-S/ --name squat01\n  hmdkit synth egocentric --camera cam.yaml --body SMPL_NEUTRAL.npz --motion easymocap/smpl \\\n      --motion-fps 30 --seconds 10 --out EE3D-S/ --name seq02 --split test\n\n\
Writes OUT/NAME in the authors' EE3D layout (events.h5 with each event's frame index, \
event_meta.json, synced_local_pose_gt.pickle, valid_joints/, Blender_Segmentation/ masks) and \
adds NAME to OUT/SPLIT.txt; OUT/NAME/hmdkit/ keeps what it was made from (model.npz, smpl/, \
trajectory.csv, hmd.yaml, camera.yaml, gt/ as hmdkit gt run writes it). The body moves \
through the motion, the camera rigid with its head (perturbed per sequence by --jitter-mm \
and --jitter-deg); four point lights and a textured 26 m2 ground; sub-frames are rendered \
wherever the image moves more than --step-px, and the events come from a sensor with \
per-pixel threshold mismatch, a refractory period and background noise. \
--background-events REC mixes a real recording's events in wherever the body does not \
cover the pixel (the paper's event augmentation)."
    )]
    Egocentric(Box<EgocentricArgs>),
    /// Write a synthetic mocap sequence for `hmdkit gt`: a procedural SMPL-layout body.
    #[command(
        after_help = "Example:\n  hmdkit synth sequence --out seq/ --frames 30\n  hmdkit gt run --trajectory seq/trajectory.csv --camera fixtures/cameras/eventego3d-intrinsics.json \\\n      --smpl-model seq/model.npz --smpl seq/smpl --out seq/gt\n\n\
Writes model.npz (a procedural body in the SMPL .npz layout: ellipsoid parts, one-hot \
weights; not SMPL), smpl/NNNNNN.json (EasyMocap: Rh, Th, poses, shapes) of the body walking \
in a z-up world, and trajectory.csv (M_WE of a headset camera rigid with the body)."
    )]
    Sequence {
        /// Output folder (smpl/, trajectory.csv, model.npz).
        #[arg(long)]
        out: PathBuf,
        /// Frames of the sequence.
        #[arg(long, default_value_t = 30, value_parser = super::count_in(1, 100_000))]
        frames: usize,
    },
}

#[derive(clap::Args)]
pub struct EgocentricArgs {
    /// The headset's event camera (any format `hmdkit camera convert` reads); the scene is
    /// rendered through this model itself.
    #[arg(long)]
    camera: PathBuf,
    /// The body: `procedural` (hmdkit's SMPL-layout body, no licence needed) or an SMPL
    /// model `.npz`.
    #[arg(long, default_value = "procedural")]
    body: String,
    /// The motion: `procedural:ACTION[,ACTION...]` (walk, wave, squat, kick, reach, turn, sit,
    /// stand; each 2 s, in turn), an EasyMocap `smpl/` folder (see --motion-fps) or an
    /// AMASS-style .npz (poses, trans, mocap_framerate, betas).
    #[arg(long, default_value = "procedural:walk,wave,squat,kick,reach,turn,sit")]
    motion: String,
    /// Frames per second of an EasyMocap motion folder.
    #[arg(long, default_value_t = 30.0)]
    motion_fps: f64,
    /// Seconds of data.
    #[arg(long, default_value_t = 4.0)]
    seconds: f64,
    /// Ground-truth poses per second.
    #[arg(long, default_value_t = 25.0)]
    fps: f64,
    /// Where the headset sits on the head: an hmd.yaml whose T_event_from_head takes the head
    /// as SMPL joint 15 with the model's axes (as OUT/NAME/hmdkit/hmd.yaml of an earlier
    /// sequence is written); default: 27 cm in front of the skull base, 10 cm above it.
    #[arg(long)]
    hmd: Option<PathBuf>,
    /// Standard deviation of the headset's offset on the head, per axis, mm.
    #[arg(long, default_value_t = 10.0)]
    jitter_mm: f64,
    /// Standard deviation of the headset's rotation on the head, per axis, degrees.
    #[arg(long, default_value_t = 3.0)]
    jitter_deg: f64,
    /// Largest image motion between two rendered sub-frames, pixels.
    #[arg(long, default_value_t = 1.0)]
    step_px: f64,
    /// Samples per pixel side (anti-aliasing).
    #[arg(long, default_value_t = 2, value_parser = super::count_in(1, 4))]
    supersample: usize,
    /// Mean contrast threshold of the sensor (log intensity).
    #[arg(long, default_value_t = 0.2)]
    threshold: f64,
    /// Background events per pixel per second.
    #[arg(long, default_value_t = 0.1)]
    noise_hz: f64,
    /// Half the lens's field of view, degrees (joints beyond it are not valid).
    #[arg(long, default_value_t = 95.0)]
    max_off_axis: f64,
    #[command(flatten)]
    place: super::Ee3dPlace,
    /// Random seed (the output is a function of the arguments).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also write the rendered image of every ground-truth frame (hmdkit/preview/NNNNNN.png).
    #[arg(long)]
    preview: bool,
    /// Event augmentation: a real recording (any format hmdkit reads, the camera's sensor
    /// size) whose events are mixed in wherever the body does not cover the pixel, replayed
    /// from its start when shorter than the sequence.
    #[arg(long)]
    background_events: Option<PathBuf>,
    /// A folder of images (png, jpg, ...): one drawn per body part, tiled over it every
    /// 0.3 m, instead of the procedural stripes (SURREAL-style textures, as grey levels).
    #[arg(long)]
    textures: Option<PathBuf>,
    /// A folder of images: one drawn per sequence and stretched over the 26 m2 ground
    /// instead of the procedural tiles (LSUN-style scenes, as the paper's).
    #[arg(long)]
    backgrounds: Option<PathBuf>,
    #[command(flatten)]
    json: super::JsonSummary,
}

#[derive(clap::Args)]
pub struct StudioArgs {
    /// The headset's event camera (any format `hmdkit camera convert` reads).
    #[arg(long)]
    camera: PathBuf,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Event-camera frames of the floor board.
    #[arg(long, default_value_t = 3, value_parser = super::count_in(1, 1000))]
    event_frames: usize,
    /// RGB cameras in the tracking rig (1 to 6).
    #[arg(long, default_value_t = 4)]
    cameras: usize,
    /// Frames of the tracked recording.
    #[arg(long, default_value_t = 10, value_parser = super::count_in(1, 100_000))]
    frames: usize,
    /// Write the recording as Motion-JPEG videos (videos/<camera>.avi) instead of images.
    #[arg(long)]
    video: bool,
    /// Also write handeye/slide.aedat4: the raw events of the floor board slid into place
    /// (for `hmdkit handeye --event-recording`).
    #[arg(long)]
    event_recording: bool,
    /// Random seed (the output is a function of the arguments).
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(clap::Args)]
pub struct BoardArgs {
    /// Camera file (any format `hmdkit camera convert` reads).
    #[arg(long)]
    camera: PathBuf,
    /// Target file.
    #[arg(long)]
    target: PathBuf,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Number of random views.
    #[arg(long, default_value_t = 40, value_parser = super::count_in(1, 10_000))]
    count: usize,
    /// Random seed (the output is a function of the arguments).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Largest off-axis angle of a board centre, degrees.
    #[arg(long, default_value_t = 78.0, value_parser = super::number_in(0.0, 180.0))]
    max_off_axis: f64,
    /// Re-use the poses of an earlier truth.json.
    #[arg(long)]
    poses: Option<PathBuf>,
    /// Add this many close-ups after the random views: the board near the lens and partly
    /// outside the image (20 or more of its corners showing), as people hold it to cover the
    /// edge of the field of view.
    #[arg(long, default_value_t = 0, conflicts_with = "poses", value_parser = super::count_in(0, 1000))]
    close_ups: usize,
    /// Samples per pixel along each axis.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=16))]
    supersample: u32,
    /// Gaussian blur sigma, pixels.
    #[arg(long, default_value_t = 0.7, value_parser = super::number_in(0.0, 50.0))]
    blur: f64,
    /// Noise sigma, in units of full scale.
    #[arg(long, default_value_t = 0.01, value_parser = super::number_in(0.0, 1.0))]
    noise: f64,
    /// Contrast: white minus black reflectance (0..1).
    #[arg(long, default_value_t = 0.76, value_parser = super::number_in(0.0, 1.0))]
    contrast: f64,
    /// Reconstruct each frame from the events of a diagonal slide ending at the pose.
    #[arg(long)]
    from_events: bool,
    /// Events: lag of the reconstruction, as a fraction of the slide duration.
    #[arg(long, default_value_t = SlideOptions::default().leak_tau, value_parser = super::number_in(0.001, 10.0))]
    leak_tau: f64,
    /// Events: slide length along each board axis, squares.
    #[arg(long, default_value_t = SlideOptions::default().slide_squares, value_parser = super::number_in(0.0, 20.0))]
    slide_squares: f64,
    /// Events: slide every view the same way instead of in alternating opposite directions.
    #[arg(long)]
    one_direction: bool,
    /// Events: write the simulated raw stream of the whole session here (.aedat4 or .h5)
    /// instead of reconstructed frames: each view held, slid, held and carried to the next.
    #[arg(long, requires = "from_events")]
    raw: Option<PathBuf>,
    /// Raw stream: mean contrast threshold (log intensity) of the pixels.
    #[arg(long, default_value_t = RawOptions::default().threshold, value_parser = super::number_in(0.01, 5.0))]
    threshold: f64,
    /// Raw stream: per-pixel standard deviation of the threshold.
    #[arg(long, default_value_t = RawOptions::default().threshold_sigma, value_parser = super::number_in(0.0, 1.0))]
    threshold_sigma: f64,
    /// Raw stream: refractory period of a pixel, microseconds.
    #[arg(long, default_value_t = RawOptions::default().refractory_us, value_parser = super::number_in(0.0, 1e6))]
    refractory_us: f64,
    /// Raw stream: background events per pixel per second.
    #[arg(long, default_value_t = RawOptions::default().noise_hz, value_parser = super::number_in(0.0, 1000.0))]
    noise_hz: f64,
    /// Raw stream: slide length, metres.
    #[arg(long, default_value_t = RawOptions::default().slide_m, value_parser = super::number_in(0.001, 1.0))]
    slide_m: f64,
    /// Raw stream: slide duration, seconds.
    #[arg(long, default_value_t = RawOptions::default().slide_s, value_parser = super::number_in(0.01, 60.0))]
    slide_s: f64,
    /// Raw stream: largest board motion between rendered sub-frames while carrying the board
    /// to the next view, pixels (slides use 0.5). Smaller is closer to a real sensor, and
    /// slower to simulate.
    #[arg(long, default_value_t = RawOptions::default().carry_step_px, value_parser = super::number_in(0.05, 100.0))]
    carry_step_px: f64,
}

pub fn run(c: Command, quiet: bool) -> Result<()> {
    match c {
        Command::Egocentric(a) => egocentric(*a, quiet),
        Command::Sequence { out, frames } => {
            crate::synth::sequence::write_sequence(&out, frames, &[])?;
            println!(
                "wrote model.npz, smpl/ ({frames} frames) and trajectory.csv to {}",
                out.display()
            );
            Ok(())
        }
        Command::Studio(a) => {
            let (camera, _) = read_camera(&a.camera, None)?;
            let studio = crate::synth::studio::Studio::reference();
            let opts = crate::synth::studio::StudioOptions {
                event_frames: a.event_frames,
                cameras: a.cameras,
                frames: a.frames,
                video: a.video,
                event_recording: a.event_recording,
                seed: a.seed,
            };
            studio.write_all(&camera, &a.out, &opts)?;
            println!(
                "wrote {}/handeye ({} event frames, {} RGB images) and {}/capture ({} cameras x {} frames{})",
                a.out.display(),
                a.event_frames,
                studio.t_world_from_rgb.len(),
                a.out.display(),
                a.cameras,
                a.frames,
                if a.video { ", videos" } else { "" }
            );
            Ok(())
        }
        Command::Board(a) => {
            let (camera, _) = read_camera(&a.camera, None)?;
            let target = Target::load(&a.target)?;
            let poses = match &a.poses {
                Some(p) => {
                    let text = std::fs::read_to_string(p)
                        .with_context(|| format!("{}: cannot read", p.display()))?;
                    let t: BoardSetTruth = serde_json::from_str(&text)
                        .with_context(|| format!("{}: not a truth.json", p.display()))?;
                    Some(poses_of_truth(&t))
                }
                None => None,
            };
            let mid = 0.5;
            let render = RenderOptions {
                supersample: a.supersample,
                blur_sigma_px: a.blur,
                noise_sigma: a.noise,
                black: mid - a.contrast / 2.0,
                white: mid + a.contrast / 2.0,
                ..Default::default()
            };
            let opts = BoardSetOptions {
                count: a.count,
                seed: a.seed,
                max_off_axis_deg: a.max_off_axis,
                render,
                from_events: a.from_events.then(|| SlideOptions {
                    leak_tau: a.leak_tau,
                    slide_squares: a.slide_squares,
                    one_direction: a.one_direction,
                    ..SlideOptions::default()
                }),
                poses,
                close_ups: a.close_ups,
            };
            if let Some(rec) = &a.raw {
                std::fs::create_dir_all(&a.out)
                    .with_context(|| format!("{}: cannot create folder", a.out.display()))?;
                let raw = RawOptions {
                    threshold: a.threshold,
                    threshold_sigma: a.threshold_sigma,
                    refractory_us: a.refractory_us,
                    noise_hz: a.noise_hz,
                    slide_m: a.slide_m,
                    slide_s: a.slide_s,
                    carry_step_px: a.carry_step_px,
                    one_direction: a.one_direction,
                    ..RawOptions::default()
                };
                let (truth, n) = crate::synth::write_raw_session(
                    &camera, &target, &opts, &raw, rec, &a.out, quiet,
                )?;
                println!(
                    "wrote {n} events of {} slide(s) to {}, and camera.yaml and truth.json to {}",
                    truth.slides.len(),
                    rec.display(),
                    a.out.display()
                );
                return Ok(());
            }
            let truth = write_board_set(&camera, &target, &opts, &a.out, quiet)?;
            println!(
                "wrote {} view(s), camera.yaml and truth.json to {}",
                truth.views.len(),
                a.out.display()
            );
            Ok(())
        }
    }
}

fn egocentric(a: EgocentricArgs, quiet: bool) -> Result<()> {
    use crate::synth::egocentric::{EgocentricOptions, MotionSource, actions};
    let (camera, _) = read_camera(&a.camera, None)?;
    let motion = match a.motion.strip_prefix("procedural:") {
        Some(list) => MotionSource::Procedural(actions::Motion::new(
            &actions::Action::parse_list(list)?,
            a.seconds,
        )?),
        None => {
            let p = std::path::Path::new(&a.motion);
            match p
                .extension()
                .and_then(|e| e.to_str())
                .map(str::to_ascii_lowercase)
            {
                Some(e) if e == "npz" => MotionSource::from_amass(p)?,
                Some(e) if e == "bvh" => anyhow::bail!(
                    "{}: BVH motions give joint positions, not SMPL parameters, and need \
                     retargeting first; give an AMASS-style .npz or an EasyMocap smpl/ folder",
                    p.display()
                ),
                _ => MotionSource::from_easymocap(p, a.motion_fps, None)?,
            }
        }
    };
    let (model, betas) = match a.body.as_str() {
        "procedural" => (
            crate::synth::body::procedural_body(&crate::synth::body::BodyOptions::default()),
            crate::synth::sequence::SHAPE.to_vec(),
        ),
        path => (
            crate::body::smpl::SmplModel::load(std::path::Path::new(path))?,
            Vec::new(),
        ),
    };
    let betas = match &motion {
        MotionSource::Frames { betas, .. } => betas.clone(),
        _ => betas,
    };
    let mut opts = EgocentricOptions {
        seconds: a.seconds,
        fps: a.fps,
        seed: a.seed,
        jitter_mm: a.jitter_mm,
        jitter_deg: a.jitter_deg,
        supersample: a.supersample as u32,
        step_px: a.step_px,
        max_off_axis_deg: a.max_off_axis,
        split: a.place.split.clone(),
        preview: a.preview,
        background_events: a.background_events.clone(),
        textures: a.textures.clone(),
        head_from_camera: a
            .hmd
            .as_ref()
            .map(|p| crate::extrinsics::handeye::read_hmd(p).map(|t| t.inverse()))
            .transpose()?,
        backgrounds: a.backgrounds.clone(),
        ..EgocentricOptions::default()
    };
    opts.sensor.threshold = a.threshold;
    opts.sensor.noise_hz = a.noise_hz;
    let t = std::time::Instant::now();
    let s = crate::synth::egocentric::generate(
        &camera,
        std::sync::Arc::new(model),
        &betas,
        &motion,
        &opts,
        &a.place.out,
        &a.place.name,
        quiet,
    )?;
    let wall = t.elapsed().as_secs_f64();
    a.json
        .print(serde_json::json!({"summary": s, "wall_s": wall}), || {
            format!(
                "{} frames, {} events ({:.0} per pose{}), {} sub-frames in {wall:.1} s -> {}",
                s.frames,
                s.events,
                s.events_per_pose,
                if s.background_events > 0 {
                    format!("; {} from the background recording", s.background_events)
                } else {
                    String::new()
                },
                s.sub_frames,
                s.sequence.display()
            )
        })
}
