//! Synthetic egocentric event sequences for any calibrated headset (the paper's EE3D-S
//! pipeline): a body moving through procedural actions or a user's EasyMocap motion, the
//! event camera rigid with its head, the scene rendered through the calibrated model itself
//! at whatever sub-frame rate the image motion needs, events from the sensor model of
//! [`super::sensor`], and the ground truth of `hmdkit gt run` written in the authors' EE3D
//! layout by `hmdkit gt ee3d`'s writer.
//!
//! The sequence folder is assembled beside its final place and renamed into it when done, so
//! a failed or interrupted run leaves no partial sequence.

pub mod actions;
pub mod background;
pub mod render;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail, ensure};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

use crate::body::easymocap::{SmplParams, write_smpl};
use crate::body::smpl::{SmplModel, apply_rh_th};
use crate::camera::{Camera, CameraModel};
use crate::events::Event;
use crate::extrinsics::trajectory::{TrajectoryRow, write_trajectory};
use crate::gt::sequence::{Alignment, GtJob};
use crate::gt::visibility::BodyParts;
use crate::synth::board::RayCache;
use crate::synth::sensor::{Sensor, SensorOptions, log_intensity};
use actions::{BodyPose, Motion};
use render::{BodySurface, Renderer, Scene};

/// Where the body's motion comes from.
pub enum MotionSource {
    /// Procedural actions.
    Procedural(Motion),
    /// EasyMocap `smpl/*.json` frames at `fps`, interpolated linearly (as the paper samples
    /// its motions at the sub-frame rate).
    Frames {
        /// The frames' poses.
        poses: Vec<BodyPose>,
        /// Their rate, frames per second.
        fps: f64,
        /// The shape of the first frame (its `shapes`).
        betas: Vec<f64>,
    },
}

impl MotionSource {
    /// EasyMocap `smpl/` frames of `dir` at `fps` (the first person of each file, or `person`).
    pub fn from_easymocap(dir: &Path, fps: f64, person: Option<i64>) -> Result<Self> {
        ensure!(
            fps.is_finite() && fps > 0.0 && fps <= 10_000.0,
            "--motion-fps must be positive (at most 10000)"
        );
        let files = crate::body::easymocap::frame_files(dir)?;
        let mut poses = Vec::with_capacity(files.len());
        let mut betas = Vec::new();
        for f in &files {
            let s = crate::body::easymocap::read_smpl(f, person)?;
            if betas.is_empty() {
                betas = s.betas();
            }
            let mut pose = s.pose24()?;
            // A root rotation in `poses` composes with Rh; fold it into Rh.
            let root = UnitQuaternion::from_scaled_axis(pose[0]);
            pose[0] = Vector3::zeros();
            let rh = (UnitQuaternion::from_scaled_axis(s.rh()?) * root).scaled_axis();
            poses.push(BodyPose {
                pose,
                rh,
                th: s.th()?,
            });
        }
        Ok(Self::Frames { poses, fps, betas })
    }

    /// An AMASS-style `.npz` (`poses` N x 66 or more: SMPL, SMPL-H or SMPL-X axis-angle, of
    /// which the root and the 21 body joints are taken; `trans` N x 3; `mocap_framerate`;
    /// `betas` optional), in AMASS's z-up world. The root rotation stays in the pose (SMPL
    /// rotates it about the pelvis, as AMASS does), `trans` becomes `Th`.
    pub fn from_amass(path: &Path) -> std::result::Result<Self, crate::error::FileError> {
        Self::from_amass_inner(path).map_err(|e| crate::error::FileError::malformed(path, e))
    }

    fn from_amass_inner(path: &Path) -> Result<Self> {
        let mut z = crate::body::npz::Npz::open(path)?;
        let poses = z.f64("poses")?;
        ensure!(
            poses.shape.len() == 2 && poses.shape[1] >= 66 && poses.shape[0] > 0,
            "'poses' is {:?}, expected N x 66 or more (SMPL, SMPL-H or SMPL-X axis-angle)",
            poses.shape
        );
        let (n, cols) = (poses.shape[0], poses.shape[1]);
        let trans = z.f64("trans")?;
        ensure!(
            trans.shape == [n, 3],
            "'trans' is {:?}, expected {n} x 3 (one per pose)",
            trans.shape
        );
        let fps = ["mocap_framerate", "mocap_frame_rate"]
            .iter()
            .find(|k| z.has(k))
            .map(|k| z.f64(k))
            .transpose()?
            .and_then(|a| a.data.first().copied())
            .context("no 'mocap_framerate' (frames per second)")?;
        ensure!(
            fps.is_finite() && fps > 0.0 && fps <= 10_000.0,
            "'mocap_framerate' is {fps}, not a rate in frames per second"
        );
        let betas = if z.has("betas") {
            z.f64("betas")?.data
        } else {
            Vec::new()
        };
        ensure!(
            poses
                .data
                .iter()
                .chain(&trans.data)
                .chain(&betas)
                .all(|x| x.is_finite()),
            "the motion holds NaN or infinity"
        );
        let poses = (0..n)
            .map(|i| {
                let row = &poses.data[i * cols..][..66];
                let mut pose: Vec<Vector3<f64>> = row
                    .chunks(3)
                    .map(|c| Vector3::new(c[0], c[1], c[2]))
                    .collect();
                // SMPL's hands (22, 23): SMPL-H and SMPL-X carry fingers instead.
                pose.resize(crate::body::smpl::NUM_JOINTS, Vector3::zeros());
                let t = &trans.data[i * 3..][..3];
                BodyPose {
                    pose,
                    rh: Vector3::zeros(),
                    th: Vector3::new(t[0], t[1], t[2]),
                }
            })
            .collect();
        Ok(Self::Frames { poses, fps, betas })
    }

    /// How long the motion lasts, seconds (unbounded for procedural actions).
    pub fn duration_s(&self) -> f64 {
        match self {
            Self::Procedural(_) => f64::INFINITY,
            Self::Frames { poses, fps, .. } => (poses.len().max(1) - 1) as f64 / fps,
        }
    }

    /// The body at `t_s`.
    pub fn pose_at(&self, t_s: f64) -> BodyPose {
        match self {
            Self::Procedural(m) => m.pose_at(t_s),
            Self::Frames { poses, fps, .. } => {
                let x = (t_s * fps).clamp(0.0, (poses.len() - 1) as f64);
                let k = (x.floor() as usize).min(poses.len().saturating_sub(2));
                let f = x - k as f64;
                let (a, b) = (&poses[k], &poses[(k + 1).min(poses.len() - 1)]);
                let lerp = |p: &Vector3<f64>, q: &Vector3<f64>| p + (q - p) * f;
                BodyPose {
                    pose: a
                        .pose
                        .iter()
                        .zip(&b.pose)
                        .map(|(p, q)| lerp(p, q))
                        .collect(),
                    rh: lerp(&a.rh, &b.rh),
                    th: lerp(&a.th, &b.th),
                }
            }
        }
    }
}

/// What [`generate`] makes.
pub struct EgocentricOptions {
    /// Seconds of data.
    pub seconds: f64,
    /// Ground-truth poses per second.
    pub fps: f64,
    /// Seed of the scene, the headset's perturbation and the sensor.
    pub seed: u64,
    /// Standard deviation of the camera's offset from its nominal place on the head, mm.
    pub jitter_mm: f64,
    /// Standard deviation of its rotation, degrees.
    pub jitter_deg: f64,
    /// Samples per pixel side when rendering.
    pub supersample: u32,
    /// Largest image motion between two rendered sub-frames, pixels.
    pub step_px: f64,
    /// The sensor's pixel model.
    pub sensor: SensorOptions,
    /// Area of the ground square, m².
    pub ground_m2: f64,
    /// Half the lens's field of view (the image circle), degrees.
    pub max_off_axis_deg: f64,
    /// The split list the sequence joins (`train`, `val`, `test`).
    pub split: String,
    /// Also write the rendered image of every ground-truth frame (`hmdkit/preview/`).
    pub preview: bool,
    /// A real recording whose events are mixed in outside the body (event augmentation).
    pub background_events: Option<PathBuf>,
    /// A folder of images, one drawn per body part, instead of the procedural stripes.
    pub textures: Option<PathBuf>,
    /// A folder of images, one drawn per sequence for the ground, instead of the tiles.
    pub backgrounds: Option<PathBuf>,
    /// The headset's place on the head, `T_head_from_camera`, instead of
    /// [`nominal_head_from_camera`] (the jitter is added to either).
    pub head_from_camera: Option<Isometry3<f64>>,
}

impl Default for EgocentricOptions {
    fn default() -> Self {
        Self {
            seconds: 4.0,
            fps: 25.0,
            seed: 1,
            jitter_mm: 10.0,
            jitter_deg: 3.0,
            supersample: 2,
            step_px: 1.0,
            sensor: SensorOptions {
                threshold: 0.2,
                threshold_sigma: 0.03,
                refractory_us: 100.0,
                noise_hz: 0.1,
            },
            ground_m2: 26.0,
            max_off_axis_deg: 95.0,
            split: "train".into(),
            preview: false,
            background_events: None,
            textures: None,
            backgrounds: None,
            head_from_camera: None,
        }
    }
}

/// What [`generate`] reports.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EgocentricSummary {
    /// The sequence folder.
    pub sequence: PathBuf,
    /// Ground-truth frames.
    pub frames: usize,
    /// Events written.
    pub events: usize,
    /// Sub-frames rendered.
    pub sub_frames: usize,
    /// Events per ground-truth pose.
    pub events_per_pose: f64,
    /// Events of the background recording mixed in.
    pub background_events: usize,
}

/// The headset camera's nominal pose on the head: `T_head_from_camera`, the head frame
/// being SMPL joint 15 with the model's axes. The camera sits 27 cm in front of the skull
/// base and 10 cm above it, looking down at the body and a little forward (the procedural
/// body's [`crate::synth::body::headset_view`] expressed relative to its head joint).
pub fn nominal_head_from_camera() -> Isometry3<f64> {
    let head = crate::synth::body::rest_joint(15).coords;
    Translation3::from(-head) * crate::synth::body::headset_view().inverse()
}

/// A per-sequence perturbation of the headset on the head (`jitter_mm`, `jitter_deg`).
fn perturbed<R: Rng>(
    nominal: &Isometry3<f64>,
    opts: &EgocentricOptions,
    rng: &mut R,
) -> Isometry3<f64> {
    let n = |s: f64, rng: &mut R| {
        Normal::new(0.0, s.max(1e-12))
            .map(|d| d.sample(rng))
            .unwrap_or(0.0)
    };
    let t = Vector3::new(
        n(opts.jitter_mm, rng),
        n(opts.jitter_mm, rng),
        n(opts.jitter_mm, rng),
    ) * 1e-3;
    let w = Vector3::new(
        n(opts.jitter_deg, rng),
        n(opts.jitter_deg, rng),
        n(opts.jitter_deg, rng),
    )
    .map(f64::to_radians);
    nominal * Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(w))
}

/// The body and the camera at one instant.
pub struct Instant {
    /// The body's vertices, world frame, metres.
    pub vertices: Vec<Point3<f64>>,
    /// Its 24 SMPL joints, world frame, metres.
    pub joints: Vec<Point3<f64>>,
    /// The headset camera's pose.
    pub t_world_from_camera: Isometry3<f64>,
    /// The head's pose (SMPL joint 15 with the model's axes).
    pub t_world_from_head: Isometry3<f64>,
    /// The body's parameters.
    pub pose: BodyPose,
}

/// A body wearing the headset: the model, its shape, its motion and where the camera sits on
/// its head.
pub struct Wearer<'a> {
    /// The body model.
    pub model: &'a SmplModel,
    /// Its shape coefficients.
    pub betas: &'a [f64],
    /// Its motion.
    pub motion: &'a MotionSource,
    /// `T_head_from_camera`.
    pub head_from_camera: Isometry3<f64>,
}

impl Wearer<'_> {
    /// The body and the camera at `t_s` seconds.
    pub fn at(&self, t_s: f64) -> Result<Instant> {
        let pose = self.motion.pose_at(t_s);
        let mut posed = self.model.forward(&pose.pose, self.betas)?;
        let head_rot = self.model.global_rotations(&pose.pose)[15];
        let model_from_head = Isometry3::from_parts(
            Translation3::from(posed.joints[15].coords),
            UnitQuaternion::from_matrix(&head_rot),
        );
        apply_rh_th(&mut posed, &pose.rh, &pose.th);
        let world_from_model = Isometry3::from_parts(
            Translation3::from(pose.th),
            UnitQuaternion::from_scaled_axis(pose.rh),
        );
        let t_world_from_head = world_from_model * model_from_head;
        Ok(Instant {
            vertices: posed.vertices,
            joints: posed.joints,
            t_world_from_camera: t_world_from_head * self.head_from_camera,
            t_world_from_head,
            pose,
        })
    }
}

/// Largest image motion, pixels, of the body's vertices (every fifth) and of ground points
/// between instants `a` and `b`.
fn image_motion(cam: &dyn CameraModel, a: &Instant, b: &Instant, ground: &[Vector3<f64>]) -> f64 {
    let (ia, ib) = (
        a.t_world_from_camera.inverse(),
        b.t_world_from_camera.inverse(),
    );
    let mut worst = 0.0f64;
    let mut check = |pa: Vector3<f64>, pb: Vector3<f64>| {
        if let (Some(x), Some(y)) = (cam.project(&pa), cam.project(&pb)) {
            worst = worst.max((x - y).norm());
        }
    };
    for (va, vb) in a.vertices.iter().zip(&b.vertices).step_by(5) {
        check((ia * va).coords, (ib * vb).coords);
    }
    for g in ground {
        let p = Point3::from(*g);
        check((ia * p).coords, (ib * p).coords);
    }
    worst
}

/// Ground points seen at instant `a` along a coarse grid of the camera's rays.
fn ground_points(rays: &RayCache, a: &Instant) -> Vec<Vector3<f64>> {
    let n = (rays.supersample * rays.supersample) as usize;
    let (w, h) = (rays.width as usize, rays.height as usize);
    let mut out = Vec::new();
    for v in (h / 16..h).step_by(h / 8) {
        for u in (w / 16..w).step_by(w / 8) {
            let r = rays.rays[(v * w + u) * n];
            let d = a.t_world_from_camera.rotation * Vector3::new(r[0], r[1], r[2]).cast::<f64>();
            let c = a.t_world_from_camera.translation.vector;
            if d.z < -1e-3 {
                let t = -c.z / d.z;
                if t < 6.0 {
                    out.push(c + d * t);
                }
            }
        }
    }
    out
}

/// Every option in its range, before anything is computed or written.
fn check_options(opts: &EgocentricOptions, motion: &MotionSource, name: &str) -> Result<()> {
    crate::gt::ee3d::check_sequence_name(name)?;
    crate::gt::ee3d::check_split(&opts.split)?;
    ensure!(
        opts.fps.is_finite() && opts.fps > 0.0 && opts.fps <= 1000.0,
        "--fps must be in (0, 1000]"
    );
    ensure!(
        opts.step_px.is_finite() && opts.step_px >= 0.1,
        "--step-px must be at least 0.1"
    );
    let in_range = |x: f64, lo: f64, hi: f64| x.is_finite() && x >= lo && x <= hi;
    ensure!(
        in_range(opts.jitter_mm, 0.0, 1000.0) && in_range(opts.jitter_deg, 0.0, 180.0),
        "--jitter-mm must be 0 to 1000 and --jitter-deg 0 to 180"
    );
    let sensor = &opts.sensor;
    ensure!(
        in_range(sensor.threshold, 1e-3, 10.0)
            && in_range(sensor.threshold_sigma, 0.0, 10.0)
            && in_range(sensor.refractory_us, 0.0, 1e6),
        "--threshold must be from 0.001 to 10 (log intensity)"
    );
    ensure!(
        in_range(sensor.noise_hz, 0.0, 1000.0),
        "--noise-hz must be from 0 to 1000 events per pixel per second"
    );
    ensure!(
        opts.max_off_axis_deg > 0.0 && opts.max_off_axis_deg <= 180.0,
        "--max-off-axis must be in (0, 180] degrees"
    );
    ensure!(
        (1..=4).contains(&opts.supersample),
        "the supersampling must be 1 to 4 samples a side"
    );
    ensure!(
        opts.ground_m2.is_finite() && opts.ground_m2 > 0.0,
        "the ground's area must be positive"
    );
    ensure!(
        opts.seconds.is_finite() && opts.seconds > 0.0,
        "--seconds must be positive"
    );
    if opts.seconds > motion.duration_s() + 1e-9 {
        bail!(
            "the motion lasts {:.3} s but --seconds asks for {} s: shorten --seconds or give a longer motion",
            motion.duration_s(),
            opts.seconds
        );
    }
    Ok(())
}

/// The random scene of a sequence, with image textures from the listed folders (drawn by
/// the seed, each file read once) where given.
fn scene_of<R: Rng>(
    rng: &mut R,
    start: &Vector3<f64>,
    opts: &EgocentricOptions,
    texture_files: &[Vec<PathBuf>; 2],
) -> Result<Scene> {
    let mut scene = Scene::random(rng, start, opts.ground_m2);
    let mut cache: std::collections::BTreeMap<PathBuf, Arc<render::Texture>> = Default::default();
    let mut texture = |p: &Path| -> Result<Arc<render::Texture>> {
        if let Some(t) = cache.get(p) {
            return Ok(t.clone());
        }
        let t = Arc::new(render::Texture::from_image(&crate::imageio::read_gray(p)?));
        cache.insert(p.to_path_buf(), t.clone());
        Ok(t)
    };
    if opts.textures.is_some() {
        let files = &texture_files[0];
        for part in scene.parts.iter_mut() {
            part.image = Some(texture(&files[rng.random_range(0..files.len())])?);
        }
    }
    if opts.backgrounds.is_some() {
        let files = &texture_files[1];
        scene.ground_image = Some(texture(&files[rng.random_range(0..files.len())])?);
    }
    Ok(scene)
}

/// Rename the finished `tmp` folder to `dest`, replacing an earlier sequence of that name only
/// once the new one is complete (the old one is moved aside first, then removed).
fn move_into_place(tmp: tempfile::TempDir, dest: &Path) -> Result<()> {
    let parent = dest.parent().unwrap_or(Path::new("."));
    let old = if dest.exists() {
        let aside = tempfile::Builder::new()
            .prefix(".replaced-")
            .tempdir_in(parent)
            .with_context(|| format!("{}: cannot create a temporary folder", parent.display()))?;
        let at = aside.path().join("old");
        std::fs::rename(dest, &at).with_context(|| {
            format!("{}: cannot move the earlier sequence aside", dest.display())
        })?;
        Some(aside)
    } else {
        None
    };
    let kept = tmp.keep();
    if let Err(e) = std::fs::rename(&kept, dest) {
        let _ = std::fs::remove_dir_all(&kept);
        if let Some(aside) = &old {
            let _ = std::fs::rename(aside.path().join("old"), dest);
        }
        return Err(
            anyhow::Error::new(e).context(format!("{}: cannot move into place", dest.display()))
        );
    }
    // Dropping `old` removes the earlier sequence.
    drop(old);
    Ok(())
}

/// The ground truth of the written sequence (`dir/hmdkit/`), through `hmdkit gt run`'s own
/// job, so synthetic truth comes from the same code as a real recording's; then the EE3D files
/// in `dir`.
fn write_ground_truth(
    camera: &Camera,
    model: &Arc<SmplModel>,
    rows: &[TrajectoryRow],
    t_camera_from_head: Isometry3<f64>,
    opts: &EgocentricOptions,
    dir: &Path,
) -> Result<()> {
    let frames = rows.len();
    let src = dir.join("hmdkit");
    let files: Vec<PathBuf> = (0..frames).map(|k| smpl_file(&src, k)).collect();
    let gt_dir = src.join("gt");
    let mut job = GtJob {
        camera: camera.clone(),
        trajectory: rows.to_vec(),
        smpl: Some((model.clone(), files)),
        vertices: false,
        keypoints: None,
        table: None,
        parts: Some(BodyParts::from_weights(model)),
        align: Alignment::Offset(0),
        max_off_axis_deg: opts.max_off_axis_deg,
        masks: true,
        person: None,
        mocap_frames: 0,
    };
    job.check()?;
    crate::gt::sequence::run_frames(
        &job,
        0..frames,
        &gt_dir,
        false,
        &indicatif::ProgressBar::hidden(),
    )?;
    crate::gt::sequence::merge(std::slice::from_ref(&gt_dir), &gt_dir)?;
    let seq = crate::gt::sequence::Sequence::read(&gt_dir.join("sequence.json"))?;
    let cam = camera.model();
    let (width, height) = cam.image_size();
    crate::gt::ee3d::write_sequence(
        &crate::gt::ee3d::Ee3dSequence {
            seq: &seq,
            gt_dir: &gt_dir,
            trajectory: rows,
            t_event_from_head: t_camera_from_head,
            width,
            height,
            frame_start_index: 0,
            j2d: crate::gt::ee3d::J2dConvention::Authors,
            camera: Some(cam),
        },
        dir,
    )?;
    Ok(())
}

/// What [`simulate`] made.
struct Simulated {
    events: usize,
    sub_frames: usize,
    background_events: usize,
}

/// Render the sequence at an adaptive sub-frame rate (each 5 ms step split so that nothing
/// moves more than `step_px` between two images), run the sensor through the images, mix the
/// background recording in, and stream the events to `dir/events.h5` with their frames.
fn simulate<R: Rng>(
    rig: &Wearer,
    renderer: &Renderer,
    opts: &EgocentricOptions,
    times: &[f64],
    dir: &Path,
    quiet: bool,
    rng: &mut R,
) -> Result<Simulated> {
    let cam = renderer.camera();
    let frames = times.len();
    let src = dir.join("hmdkit");
    let body_of = |i: &Instant| renderer.render(&i.t_world_from_camera, &i.vertices);
    let (w, h) = cam.image_size();
    let mut a = rig.at(0.0)?;
    let first = body_of(&a);
    let mut sensor = Sensor::new(w as usize, log_intensity(first.radiance), &opts.sensor, rng)?;
    let frame_times_us: Vec<i64> = times.iter().map(|t| (t * 1e6).round() as i64).collect();
    let mut background = match &opts.background_events {
        Some(p) => Some(background::Background::open(p, cam.image_size())?),
        None => None,
    };
    let h5_path = dir.join("events.h5");
    let mut h5 = crate::events::h5::EventsH5Writer::create(&h5_path)?;
    let mut events: Vec<Event> = Vec::new();
    let mut sub_frames = 1usize;
    let coarse_s = 0.005;
    let steps = (opts.seconds / coarse_s).ceil() as usize;
    let pb = crate::util::progress(steps as u64, "rendering", quiet);
    for c in 0..steps {
        let (ta, tb) = (
            c as f64 * coarse_s,
            ((c + 1) as f64 * coarse_s).min(opts.seconds),
        );
        if opts.preview {
            let k = (ta * opts.fps).round() as usize;
            if k < times.len() && ((k as f64) / opts.fps - ta).abs() < 1e-9 {
                let img = body_of(&a);
                let g = crate::imageio::GrayImage::from_unit_f32(w, h, &img.radiance);
                crate::imageio::write_png(&src.join(format!("preview/{k:06}.png")), &g)?;
            }
        }
        let b = rig.at(tb)?;
        let ground = ground_points(renderer.rays(), &a);
        let n = (image_motion(cam, &a, &b, &ground) / opts.step_px)
            .ceil()
            .clamp(1.0, 500.0) as usize;
        for j in 1..=n {
            let t0 = ta + (tb - ta) * (j - 1) as f64 / n as f64;
            let t1 = ta + (tb - ta) * j as f64 / n as f64;
            let inst = if j == n { None } else { Some(rig.at(t1)?) };
            let img = body_of(inst.as_ref().unwrap_or(&b));
            sensor.step(
                Some(log_intensity(img.radiance.iter().copied())),
                t0 * 1e6,
                t1 * 1e6,
                0,
                rng,
                &mut events,
            );
            if let Some(bg) = background.as_mut() {
                bg.mix((t1 * 1e6).floor() as i64, &img.body, &mut events)?;
            }
            sub_frames += 1;
        }
        if background.is_some() {
            // Both sources are in time order; merge them (stable: ties keep their order).
            events.sort_by_key(|e| e.t_us);
        }
        for e in events.drain(..) {
            h5.push(
                &e,
                crate::events::convert::frame_index(e.t_us, &frame_times_us),
            )?;
        }
        a = b;
        pb.inc(1);
    }
    pb.finish_and_clear();
    if opts.preview && frames > 0 {
        // The last frame's image (the loop above wrote those at the coarse steps' starts).
        let k = frames - 1;
        let path = src.join(format!("preview/{k:06}.png"));
        if !path.exists() {
            let img = body_of(&rig.at(times[k])?);
            let g = crate::imageio::GrayImage::from_unit_f32(w, h, &img.radiance);
            crate::imageio::write_png(&path, &g)?;
        }
    }
    Ok(Simulated {
        events: h5.finish()?,
        sub_frames,
        background_events: background.map_or(0, |b| b.mixed),
    })
}

/// Frame `k`'s SMPL parameters in the sources folder `src`.
fn smpl_file(src: &Path, k: usize) -> PathBuf {
    src.join(format!("smpl/{k:06}.json"))
}

/// What a sequence is made from, in `src` (`OUT/NAME/hmdkit/`): the model, the camera, the
/// SMPL parameters of every frame, the headset's trajectory and its place on the head. Returns
/// the trajectory.
fn write_sources(
    src: &Path,
    camera: &Camera,
    model: &SmplModel,
    betas: &[f64],
    instants: &[Instant],
    times: &[f64],
    t_camera_from_head: &Isometry3<f64>,
) -> Result<Vec<TrajectoryRow>> {
    model.save(&src.join("model.npz"))?;
    crate::util::write_atomic(
        &src.join("camera.yaml"),
        crate::camera::formats::format_camera(
            camera,
            &crate::camera::formats::CameraMeta::default(),
            crate::camera::formats::CameraFormat::Hmdkit,
        )?
        .as_bytes(),
    )?;
    let mut rows = Vec::with_capacity(instants.len());
    for (k, i) in instants.iter().enumerate() {
        let p = SmplParams {
            id: 0,
            rh: vec![i.pose.rh.as_slice().to_vec()],
            th: vec![i.pose.th.as_slice().to_vec()],
            poses: vec![i.pose.pose.iter().flat_map(|w| [w.x, w.y, w.z]).collect()],
            shapes: vec![betas.to_vec()],
        };
        write_smpl(&smpl_file(src, k), &[p])?;
        rows.push(TrajectoryRow {
            frame: k,
            name: format!("{k:06}"),
            time_s: times[k],
            status: "solved".into(),
            views: vec![],
            residual_px: None,
            t_head_from_world: Some(i.t_world_from_head.inverse()),
            t_event_from_world: Some(i.t_world_from_camera.inverse()),
        });
    }
    write_trajectory(&src.join("trajectory.csv"), &rows)?;
    let hmd = serde_json::json!({
        "convention": "T_event_from_head (row-major 4x4, metres): the event camera from the \
            head, SMPL joint 15 with the model's axes (hmdkit synth egocentric)",
        "T_event_from_head": crate::geometry::iso_to_rows(t_camera_from_head),
    });
    crate::util::write_atomic(
        &src.join("hmd.yaml"),
        serde_yaml_ng::to_string(&hmd)?.as_bytes(),
    )?;
    Ok(rows)
}

/// Make sequence `name` in the EE3D root `root`: `root/name/` (events.h5, event_meta.json,
/// the pickles, valid_joints/, Blender_Segmentation/) and, under `root/name/hmdkit/`, what it
/// was made from (the model, `smpl/`, the trajectory, the camera, `gt/`), and add it to the
/// split list.
#[allow(clippy::too_many_arguments)]
pub fn generate(
    camera: &Camera,
    model: Arc<SmplModel>,
    betas: &[f64],
    motion: &MotionSource,
    opts: &EgocentricOptions,
    root: &Path,
    name: &str,
    quiet: bool,
) -> Result<EgocentricSummary> {
    check_options(opts, motion, name)?;
    // Texture folders are listed before anything is written: one without images is an error.
    let list = |d: &Option<PathBuf>| -> Result<Vec<PathBuf>> {
        match d {
            Some(d) => Ok(crate::calib::pipeline::list_images(d)?),
            None => Ok(Vec::new()),
        }
    };
    let texture_files = [list(&opts.textures)?, list(&opts.backgrounds)?];
    let cam = camera.model();
    let frames = (opts.seconds * opts.fps).floor() as usize + 1;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.seed);
    let nominal = opts
        .head_from_camera
        .unwrap_or_else(nominal_head_from_camera);
    let head_from_camera = perturbed(&nominal, opts, &mut rng);
    let rig = Wearer {
        model: &model,
        betas,
        motion,
        head_from_camera,
    };
    // The camera must see the body: most ground-truth frames image at least half the joints.
    let times: Vec<f64> = (0..frames).map(|k| k as f64 / opts.fps).collect();
    // Per frame only what the files need, so memory does not grow with the body's size.
    let mut seeing = 0usize;
    let mut instants: Vec<Instant> = Vec::with_capacity(frames);
    for t in &times {
        let mut i = rig.at(*t)?;
        // The joints as the ground truth will image them.
        let joints16 = crate::body::skeleton::smpl24()
            .apply(&i.joints.iter().map(|j| Some(*j)).collect::<Vec<_>>())?;
        let seen = crate::gt::transform::ego_joints(
            cam,
            &i.t_world_from_camera.inverse(),
            &joints16,
            opts.max_off_axis_deg,
        )
        .iter()
        .filter(|e| e.imaged == crate::gt::transform::Imaged::InImage)
        .count();
        seeing += (seen >= 8) as usize;
        i.vertices = Vec::new();
        instants.push(i);
    }
    ensure!(
        seeing * 2 >= frames,
        "the camera sees at least half of the body's joints in only {seeing} of {frames} frames: \
         it does not look at the body (check the camera file, or the motion's orientation)"
    );

    // Build in a temporary folder beside the final one.
    std::fs::create_dir_all(root).with_context(|| format!("{}: cannot create", root.display()))?;
    let final_dir = root.join(name);
    let tmp = tempfile::Builder::new()
        .prefix(&format!(".{name}.partial-"))
        .tempdir_in(root)
        .with_context(|| format!("{}: cannot create a temporary folder", root.display()))?;
    let dir = tmp.path();
    let src = dir.join("hmdkit");
    std::fs::create_dir_all(src.join("smpl"))?;
    if opts.preview {
        std::fs::create_dir_all(src.join("preview"))?;
    }
    let t_camera_from_head = head_from_camera.inverse();
    let rows = write_sources(
        &src,
        camera,
        &model,
        betas,
        &instants,
        &times,
        &t_camera_from_head,
    )?;

    // Render and simulate.
    let start = instants[0].t_world_from_camera.translation.vector;
    let scene = scene_of(&mut rng, &start, opts, &texture_files)?;
    let renderer = Renderer::new(cam, opts.supersample, scene, BodySurface::of(&model, betas));
    let simulated = simulate(&rig, &renderer, opts, &times, dir, quiet, &mut rng)?;

    write_ground_truth(camera, &model, &rows, t_camera_from_head, opts, dir)?;
    move_into_place(tmp, &final_dir)?;
    crate::gt::ee3d::add_to_split(root, &opts.split, name)?;
    Ok(EgocentricSummary {
        sequence: final_dir,
        frames,
        events: simulated.events,
        sub_frames: simulated.sub_frames,
        events_per_pose: simulated.events as f64 / frames as f64,
        background_events: simulated.background_events,
    })
}
