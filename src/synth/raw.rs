//! A raw event stream of a calibration session, ESIM-style: the board is held, slid a few
//! centimetres in its own plane, held again and carried, fast and wobbling, to the next view.
//!
//! Sub-frames are rendered adaptively (the board moves at most `max_step_px` between two
//! during slides, `carry_step_px` during carries); the events between them come from the
//! sensor model of [`super::sensor`] (per-pixel thresholds around `threshold`, the refractory
//! period `refractory_us`, background events at `noise_hz` per pixel).

use anyhow::{Result, ensure};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::board::{RayCache, RenderOptions, render_reflectance};
use super::events::{pose_along_slide, slide_direction};
use super::sensor::{Sensor, SensorOptions};
use crate::camera::CameraModel;
use crate::events::Event;
use crate::imageio::blur_f32;
use crate::target::Target;

/// The sensor and the session's timing.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RawOptions {
    /// Mean log-intensity contrast threshold (ON and OFF).
    pub threshold: f64,
    /// Per-pixel standard deviation of the threshold.
    pub threshold_sigma: f64,
    /// Refractory period, microseconds.
    pub refractory_us: f64,
    /// Background events per pixel per second.
    pub noise_hz: f64,
    /// Slide length in the board plane, metres.
    pub slide_m: f64,
    /// Slide duration (smooth start and stop), seconds.
    pub slide_s: f64,
    /// Still time before and after each slide, seconds.
    pub hold_s: f64,
    /// Carry to the next view, seconds.
    pub carry_s: f64,
    /// Largest board motion between sub-frames while sliding, pixels.
    pub max_step_px: f64,
    /// Largest board motion between sub-frames while carrying, pixels.
    pub carry_step_px: f64,
    /// Slide every view the same way.
    #[serde(default)]
    pub one_direction: bool,
    /// Time of the first sub-frame, microseconds (Unix time, as DV writes).
    pub t0_us: i64,
}

impl RawOptions {
    /// The sensor's pixel model of these options.
    pub fn sensor(&self) -> SensorOptions {
        SensorOptions {
            threshold: self.threshold,
            threshold_sigma: self.threshold_sigma,
            refractory_us: self.refractory_us,
            noise_hz: self.noise_hz,
        }
    }
}

impl Default for RawOptions {
    fn default() -> Self {
        Self {
            threshold: 0.2,
            threshold_sigma: 0.03,
            refractory_us: 200.0,
            noise_hz: 0.1,
            slide_m: 0.1,
            slide_s: 0.6,
            hold_s: 0.3,
            carry_s: 0.4,
            max_step_px: 0.5,
            carry_step_px: 3.0,
            one_direction: false,
            t0_us: 1_766_000_000_000_000,
        }
    }
}

/// One slide of the truth: the board moves from `t_start_us` to `t_end_us` and ends at the
/// view's pose.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SlideTruth {
    /// Where the slide starts, microseconds.
    pub t_start_us: i64,
    /// Where the slide ends, microseconds.
    pub t_end_us: i64,
    /// Slide direction in the board frame (unit squares per axis).
    pub direction: [f64; 2],
    /// `T_camera_from_board` at the start of the slide (row-major 4x4, metres).
    pub t_camera_from_board_start: [[f64; 4]; 4],
}

/// `T_camera_from_board` at `t_us` during `slide`, which ends at `end` after `slide_m`
/// metres (the truth for an image made at that time).
pub fn slide_pose_at(
    slide: &SlideTruth,
    end: &Isometry3<f64>,
    slide_m: f64,
    t_us: i64,
) -> Isometry3<f64> {
    let s = (t_us - slide.t_start_us) as f64 / (slide.t_end_us - slide.t_start_us).max(1) as f64;
    pose_along_slide(
        end,
        slide.direction,
        slide_m / std::f64::consts::SQRT_2,
        ease(s),
    )
}

/// Position along a slide at fraction `s` of its duration: a smooth start and stop.
fn ease(s: f64) -> f64 {
    0.5 - 0.5 * (std::f64::consts::PI * s.clamp(0.0, 1.0)).cos()
}

/// A piece of the session: the board pose as a function of the piece's time fraction.
enum Piece {
    Hold(Isometry3<f64>),
    Slide {
        end: Isometry3<f64>,
        dir: [f64; 2],
        len: f64,
    },
    Carry {
        from: Isometry3<f64>,
        to: Isometry3<f64>,
        wobble: Vector3<f64>,
    },
}

impl Piece {
    fn pose(&self, s: f64) -> Isometry3<f64> {
        match self {
            Piece::Hold(p) => *p,
            Piece::Slide { end, dir, len } => pose_along_slide(end, *dir, *len, ease(s)),
            Piece::Carry { from, to, wobble } => {
                let e = ease(s);
                let t = from.translation.vector.lerp(&to.translation.vector, e)
                    + wobble * (std::f64::consts::PI * s).sin();
                let q = from.rotation.slerp(&to.rotation, e)
                    * UnitQuaternion::from_scaled_axis(
                        wobble * 4.0 * (std::f64::consts::TAU * s).sin(),
                    );
                Isometry3::from_parts(Translation3::from(t), q)
            }
        }
    }
}

/// Simulate the session through the board poses (`T_camera_from_board` at the end of each
/// slide). Returns the time-ordered events and the slides' truth.
pub fn simulate_session<R: Rng>(
    cam: &dyn CameraModel,
    target: &Target,
    final_poses: &[Isometry3<f64>],
    opts: &RawOptions,
    render: &RenderOptions,
    rng: &mut R,
    progress: &indicatif::ProgressBar,
) -> Result<(Vec<Event>, Vec<SlideTruth>)> {
    ensure!(
        opts.threshold > 0.0 && opts.threshold_sigma >= 0.0,
        "the contrast threshold must be positive"
    );
    ensure!(
        opts.slide_s > 0.0 && opts.hold_s >= 0.0 && opts.carry_s > 0.0,
        "slide and carry durations must be positive"
    );
    ensure!(
        opts.max_step_px >= 0.05 && opts.carry_step_px >= 0.05,
        "the sub-frame steps must be at least 0.05 px (got {} and {} px)",
        opts.max_step_px,
        opts.carry_step_px
    );
    let (w, h) = cam.image_size();
    let rays = RayCache::new(cam, 2);
    let mut pieces: Vec<(Piece, f64, f64)> = Vec::new(); // (piece, duration s, step px)
    let mut slides = Vec::new();
    let mut t = 0.0f64;
    let len = opts.slide_m / std::f64::consts::SQRT_2;
    for (k, end) in final_poses.iter().enumerate() {
        let dir = slide_direction(k, opts.one_direction);
        let start = pose_along_slide(end, dir, len, 0.0);
        if k > 0 {
            let prev = &final_poses[k - 1];
            let wobble = Vector3::new(
                rng.random_range(-0.05..0.05),
                rng.random_range(-0.05..0.05),
                rng.random_range(-0.03..0.03),
            );
            pieces.push((
                Piece::Carry {
                    from: *prev,
                    to: start,
                    wobble,
                },
                opts.carry_s,
                opts.carry_step_px,
            ));
            t += opts.carry_s;
        }
        pieces.push((Piece::Hold(start), opts.hold_s, 0.0));
        t += opts.hold_s;
        slides.push(SlideTruth {
            t_start_us: opts.t0_us + (t * 1e6).round() as i64,
            t_end_us: opts.t0_us + ((t + opts.slide_s) * 1e6).round() as i64,
            direction: dir,
            t_camera_from_board_start: crate::geometry::iso_to_rows(&start),
        });
        pieces.push((
            Piece::Slide {
                end: *end,
                dir,
                len,
            },
            opts.slide_s,
            opts.max_step_px,
        ));
        t += opts.slide_s;
        pieces.push((Piece::Hold(*end), opts.hold_s, 0.0));
        t += opts.hold_s;
    }
    progress.set_length(pieces.len() as u64);

    let log_image = |pose: &Isometry3<f64>| -> Result<Vec<f32>> {
        let mut v = render_reflectance(&rays, target, pose, render);
        blur_f32(w, h, &mut v, render.blur_sigma_px)?;
        Ok(super::sensor::log_intensity(v))
    };
    let first = log_image(&pieces[0].0.pose(0.0))?;
    let mut sensor = Sensor::new(w as usize, first, &opts.sensor(), rng)?;
    let mut events = Vec::new();
    let corners = target.corners_board();
    let mut t_start = 0.0f64;
    for (piece, dur, step_px) in &pieces {
        // Sub-frames: a coarse pass measures the image motion, then each coarse interval is
        // split so the board moves at most `step_px` between sub-frames.
        let mut times = vec![0.0f64];
        if *step_px > 0.0 {
            const COARSE: usize = 32;
            let px = |s: f64| -> Vec<Option<nalgebra::Point2<f64>>> {
                let pose = piece.pose(s);
                corners
                    .iter()
                    .map(|p| cam.project(&(pose * p).coords))
                    .collect()
            };
            let mut last = px(0.0);
            for i in 1..=COARSE {
                let s = i as f64 / COARSE as f64;
                let cur = px(s);
                let moved = last
                    .iter()
                    .zip(&cur)
                    .filter_map(|(a, b)| Some((a.as_ref()? - b.as_ref()?).norm()))
                    .fold(0.0, f64::max);
                let n = (moved / step_px).ceil().clamp(1.0, 2000.0) as usize;
                let s0 = (i - 1) as f64 / COARSE as f64;
                times.extend((1..=n).map(|j| s0 + (s - s0) * j as f64 / n as f64));
                last = cur;
            }
        } else {
            times.push(1.0);
        }
        for pair in times.windows(2) {
            let cur = if *step_px > 0.0 {
                Some(log_image(&piece.pose(pair[1]))?)
            } else {
                None
            };
            let ta = (t_start + pair[0] * dur) * 1e6;
            let tb = (t_start + pair[1] * dur) * 1e6;
            sensor.step(cur, ta, tb, opts.t0_us, rng, &mut events);
        }
        t_start += dur;
        progress.inc(1);
    }
    Ok((events, slides))
}

/// [`simulate_session`] with a seeded generator.
pub fn simulate_session_seeded(
    cam: &dyn CameraModel,
    target: &Target,
    final_poses: &[Isometry3<f64>],
    opts: &RawOptions,
    render: &RenderOptions,
    seed: u64,
) -> Result<(Vec<Event>, Vec<SlideTruth>)> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    simulate_session(
        cam,
        target,
        final_poses,
        opts,
        render,
        &mut rng,
        &indicatif::ProgressBar::hidden(),
    )
}
