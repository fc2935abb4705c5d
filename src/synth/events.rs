//! Frames reconstructed from the events of a sliding board, the way users calibrate.
//!
//! The board slides diagonally in its own plane and stops at the final pose. Sub-frames are
//! rendered along the slide; each pixel fires an event whenever its log intensity moves by
//! the contrast threshold from its last event. The reconstruction integrates the events
//! (starting from the first sub-frame) through a leaky first-order lag of time constant
//! `leak_tau`, so it trails the true intensity: the frame at the end of the slide shows the
//! board at its final pose with trailing edges along the slide, quantised by the threshold.

use anyhow::Result;
use nalgebra::{Isometry3, Translation3, Vector3};
use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::board::{RayCache, RenderOptions, finish_image, render_reflectance};
use crate::imageio::GrayImage;
use crate::target::Target;

/// How the slide and the event camera are simulated.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SlideOptions {
    /// Sub-frames rendered along the slide.
    pub sub_frames: usize,
    /// Slide length along each board axis, in squares.
    pub slide_squares: f64,
    /// Log-intensity contrast threshold of the event camera.
    pub threshold: f64,
    /// Time constant of the reconstruction's lag, as a fraction of the slide duration.
    pub leak_tau: f64,
    /// Contrast of the reconstruction around mid-grey (E2VID frames are flat), 0..1.
    pub contrast: f64,
    /// Slide every view the same way (as a careless recording does) instead of in
    /// alternating opposite directions.
    #[serde(default)]
    pub one_direction: bool,
}

impl Default for SlideOptions {
    fn default() -> Self {
        Self {
            sub_frames: 32,
            slide_squares: 1.5,
            threshold: 0.12,
            leak_tau: 0.08,
            contrast: 0.7,
            one_direction: false,
        }
    }
}

/// Slide direction (diagonal in the board plane, one square per axis) of view `k`:
/// consecutive pairs of views slide in opposite directions and the two diagonals alternate,
/// or all views slide along `(1, 1)` when `one_direction` is set.
pub fn slide_direction(k: usize, one_direction: bool) -> [f64; 2] {
    const D: [[f64; 2]; 4] = [[1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0]];
    if one_direction { D[0] } else { D[k % 4] }
}

/// Board pose at slide time `tau` in `[0, 1]`, ending at `final_pose`.
pub fn pose_along_slide(
    final_pose: &Isometry3<f64>,
    dir: [f64; 2],
    length_m: f64,
    tau: f64,
) -> Isometry3<f64> {
    let offset_board = Vector3::new(dir[0], dir[1], 0.0) * (length_m * (tau - 1.0));
    let offset_cam = final_pose.rotation * offset_board;
    Isometry3::from_parts(
        Translation3::from(final_pose.translation.vector + offset_cam),
        final_pose.rotation,
    )
}

/// Reconstruct the frame at the end of a slide from simulated events.
pub fn render_from_slide<R: Rng>(
    rays: &RayCache,
    target: &Target,
    final_pose: &Isometry3<f64>,
    dir: [f64; 2],
    slide: &SlideOptions,
    render: &RenderOptions,
    rng: &mut R,
) -> Result<GrayImage> {
    let length = slide.slide_squares * target.square_size_m;
    let eps = 0.02f32;
    let log_img = |tau: f64| -> Vec<f32> {
        let pose = pose_along_slide(final_pose, dir, length, tau);
        render_reflectance(rays, target, &pose, render)
            .into_iter()
            .map(|x| (x + eps).ln())
            .collect()
    };
    let first = log_img(0.0);
    // Per pixel: the event integral (the last event's level) and the lagging reconstruction.
    let mut level = first.clone();
    let mut recon = first;
    let c = slide.threshold as f32;
    let steps = slide.sub_frames.max(2);
    let dt = 1.0 / (steps - 1) as f32;
    let follow = 1.0 - (-dt / slide.leak_tau as f32).exp();
    for k in 1..steps {
        let cur = log_img(k as f64 * dt as f64);
        recon
            .par_iter_mut()
            .zip(level.par_iter_mut())
            .zip(cur.par_iter())
            .for_each(|((rec, lev), &lc)| {
                // Events: one per threshold crossing since the last event.
                while lc - *lev >= c {
                    *lev += c;
                }
                while *lev - lc >= c {
                    *lev -= c;
                }
                *rec += (*lev - *rec) * follow;
            });
    }
    let k = slide.contrast as f32;
    let img: Vec<f32> = recon
        .into_iter()
        .map(|a| 0.5 + k * (a.exp() - eps - 0.5))
        .collect();
    finish_image(rays.width, rays.height, img, render, rng)
}
