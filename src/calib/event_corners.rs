//! Corners refined against the events themselves instead of the reconstructed image.
//!
//! The image that the board is detected on is an integral of the events along the motion: it
//! carries every flow line's own noise (streaks) into the corner's neighbourhood. The events'
//! image before integration ([`Frame::edges`]) is the brightness derivative along the motion
//! `u`, which is sharp and local. Around each detected corner it is fitted with the derivative
//! of a blurred checkerboard saddle, `k u . grad S + m` with
//! `S = erf(d_a / (sigma sqrt 2)) erf(d_b / (sigma sqrt 2))` (`d_a`, `d_b` the distances to the
//! two grid lines through the corner): the corner, the two line angles and the blur are
//! fitted by Nelder-Mead (argmin), `k` and `m` by linear least squares at each step.

use argmin::core::{CostFunction, Executor};
use argmin::solver::neldermead::NelderMead;
use libm::erf;
use nalgebra::Point2;
use rayon::prelude::*;

use super::event_frames::Frame;
use crate::target::Target;
use crate::target::detect::Detection;

/// Detect the board on a frame's image (cut to where it holds anything), with `parts` the
/// largest part of it where the whole is not found, and, with `refine`, refit its corners on
/// the events ([`refine_corners`]).
pub fn detect_on_frame(
    frame: &Frame,
    target: &Target,
    parts: bool,
    refine: bool,
) -> anyhow::Result<Option<Detection>> {
    let (img, [ox, oy]) = frame.board_image(24);
    let Some(mut d) = crate::target::part::detect_whole_or_part(&img, target, parts)? else {
        return Ok(None);
    };
    for c in &mut d.corners {
        c.x += ox as f64;
        c.y += oy as f64;
    }
    if refine {
        d.corners = refine_corners(frame, &d.corners, d.grid.0, d.grid.1).0;
    }
    Ok(Some(d))
}

/// One corner's neighbourhood: pixels `(x, y, g)` and the motion direction there.
struct Patch {
    px: Vec<[f64; 3]>,
    u: [f64; 2],
}

impl Patch {
    /// The model's sum of squared residuals for `q = [cx, cy, angle_a, angle_b, ln sigma]`,
    /// with the best `k` and `m`; and the fraction of the variance it explains.
    fn fit(&self, q: &[f64]) -> (f64, f64) {
        let sigma = q[4].exp().clamp(0.3, 6.0);
        let na = [-q[2].sin(), q[2].cos()];
        let nb = [-q[3].sin(), q[3].cos()];
        let s2 = sigma * std::f64::consts::SQRT_2;
        let phi = |d: f64| {
            (2.0 / std::f64::consts::PI).sqrt() / sigma * (-(d * d) / (2.0 * sigma * sigma)).exp()
        };
        let ua = self.u[0] * na[0] + self.u[1] * na[1];
        let ub = self.u[0] * nb[0] + self.u[1] * nb[1];
        let n = self.px.len() as f64;
        let (mut sf, mut sg, mut sff, mut sfg, mut sgg) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for p in &self.px {
            let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
            let da = na[0] * dx + na[1] * dy;
            let db = nb[0] * dx + nb[1] * dy;
            let f = phi(da) * erf(db / s2) * ua + erf(da / s2) * phi(db) * ub;
            sf += f;
            sg += p[2];
            sff += f * f;
            sfg += f * p[2];
            sgg += p[2] * p[2];
        }
        let vf = sff - sf * sf / n;
        let vg = (sgg - sg * sg / n).max(1e-12);
        let cfg = sfg - sf * sg / n;
        if vf <= 1e-12 {
            return (vg, 0.0);
        }
        let ss = vg - cfg * cfg / vf;
        (ss.max(0.0), 1.0 - ss / vg)
    }
}

impl CostFunction for Patch {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, q: &Self::Param) -> Result<f64, argmin::core::Error> {
        Ok(self.fit(q).0)
    }
}

/// Refine the corners of one detection (canonical order: `rows` rows of `cols`) against the
/// frame's events. A corner whose fit fails, explains little of its neighbourhood or moves
/// further than a third of its window keeps its detected position. Returns the corners and
/// how many were refined.
pub fn refine_corners(
    frame: &Frame,
    corners: &[Point2<f64>],
    rows: usize,
    cols: usize,
) -> (Vec<Point2<f64>>, usize) {
    let (w, h) = (frame.image.width as i64, frame.image.height as i64);
    if corners.len() != rows * cols || rows < 2 || cols < 2 {
        return (corners.to_vec(), 0);
    }
    let out: Vec<(Point2<f64>, bool)> = (0..corners.len())
        .into_par_iter()
        .map(|i| {
            let c0 = corners[i];
            let (r, c) = (i / cols, i % cols);
            let along_row = if c + 1 < cols {
                corners[i + 1] - c0
            } else {
                c0 - corners[i - 1]
            };
            let along_col = if r + 1 < rows {
                corners[i + cols] - c0
            } else {
                c0 - corners[i - cols]
            };
            let spacing = along_row.norm().min(along_col.norm());
            let radius = (0.45 * spacing).clamp(2.5, 15.0);
            let mut px = Vec::new();
            let rr = radius.ceil() as i64;
            let (cx, cy) = (c0.x.round() as i64, c0.y.round() as i64);
            for y in (cy - rr).max(0)..=(cy + rr).min(h - 1) {
                for x in (cx - rr).max(0)..=(cx + rr).min(w - 1) {
                    let d = ((x as f64 - c0.x).powi(2) + (y as f64 - c0.y).powi(2)).sqrt();
                    if d <= radius {
                        px.push([x as f64, y as f64, frame.edges[(y * w + x) as usize] as f64]);
                    }
                }
            }
            if px.len() < 12 {
                return (c0, false);
            }
            let patch = Patch {
                px,
                u: frame.motion_direction(c0.x, c0.y),
            };
            let start = vec![
                c0.x,
                c0.y,
                along_row.y.atan2(along_row.x),
                along_col.y.atan2(along_col.x),
                1.0f64.ln(),
            ];
            let steps = [0.4, 0.4, 0.05, 0.05, 0.3];
            let mut simplex = vec![start.clone()];
            for (k, s) in steps.iter().enumerate() {
                let mut v = start.clone();
                v[k] += s;
                simplex.push(v);
            }
            let Ok(solver) = NelderMead::new(simplex).with_sd_tolerance(1e-8) else {
                return (c0, false);
            };
            let Ok(res) = Executor::new(patch, solver)
                .configure(|s| s.max_iters(250))
                .run()
            else {
                return (c0, false);
            };
            let Some(q) = res.state().best_param.clone() else {
                return (c0, false);
            };
            let (_, explained) = res
                .problem
                .problem
                .as_ref()
                .map(|p| p.fit(&q))
                .unwrap_or((0.0, 0.0));
            let c1 = Point2::new(q[0], q[1]);
            if explained < 0.3 || (c1 - c0).norm() > radius / 3.0 {
                return (c0, false);
            }
            (c1, true)
        })
        .collect();
    let refined = out.iter().filter(|(_, r)| *r).count();
    (out.into_iter().map(|(p, _)| p).collect(), refined)
}
