//! Frames reconstructed from the events of a sliding board, the way users calibrate.
//!
//! The board slides diagonally in its own plane and stops at the final pose. Sub-frames are
//! rendered along the slide; each pixel fires an event whenever its log intensity moves by
//! the contrast threshold from its last event; the frame at the end of the slide is a leaky
//! integration of those events. Edges the board crossed recently are strong, older ones
//! fade: the frame shows the board at its final pose with trails along the slide.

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
    /// Leak time constant, as a fraction of the slide duration.
    pub leak_tau: f64,
}

impl Default for SlideOptions {
    fn default() -> Self {
        Self {
            sub_frames: 24,
            slide_squares: 1.3,
            threshold: 0.12,
            leak_tau: 0.6,
        }
    }
}

/// Slide direction (unit diagonal in the board plane) of view `k`: consecutive pairs of
/// views slide in opposite directions, and the two diagonals alternate.
pub fn slide_direction(k: usize) -> [f64; 2] {
    const D: [[f64; 2]; 4] = [[1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0]];
    D[k % 4]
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
    let n_px = (rays.width * rays.height) as usize;
    let length = slide.slide_squares * target.square_size_m;
    let eps = 0.02f32;
    let log_img = |tau: f64| -> Vec<f32> {
        let pose = pose_along_slide(final_pose, dir, length, tau);
        render_reflectance(rays, target, &pose, render)
            .into_iter()
            .map(|x| (x + eps).ln())
            .collect()
    };
    let mut prev = log_img(0.0);
    let mut reference = prev.clone();
    let mut acc = vec![0f32; n_px];
    let c = slide.threshold as f32;
    let tau_leak = slide.leak_tau as f32;
    let steps = slide.sub_frames.max(2);
    for k in 1..steps {
        let t0 = (k - 1) as f32 / (steps - 1) as f32;
        let t1 = k as f32 / (steps - 1) as f32;
        let cur = log_img(t1 as f64);
        acc.par_iter_mut()
            .zip(reference.par_iter_mut())
            .zip(prev.par_iter().zip(cur.par_iter()))
            .for_each(|((a, r), (&lp, &lc))| {
                let fire = |level: f32| {
                    let frac = if lc != lp {
                        ((level - lp) / (lc - lp)).clamp(0.0, 1.0)
                    } else {
                        1.0
                    };
                    let t = t0 + frac * (t1 - t0);
                    (-(1.0 - t) / tau_leak).exp()
                };
                while lc - *r >= c {
                    *r += c;
                    *a += c * fire(*r);
                }
                while *r - lc >= c {
                    *r -= c;
                    *a -= c * fire(*r);
                }
            });
        prev = cur;
    }
    let span = ((render.white as f32 + eps) / (render.black as f32 + eps)).ln();
    let gain = 0.4 / span;
    let img: Vec<f32> = acc.into_iter().map(|a| 0.5 + gain * a).collect();
    finish_image(rays.width, rays.height, img, render, rng)
}
