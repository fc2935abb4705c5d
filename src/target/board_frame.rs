//! Corners of frames reconstructed from events (E2VID and the like), fitted with the trail.
//!
//! Such a frame lags the motion of the board slid in front of the camera: every edge trails
//! along the slide. Pulled back onto the board plane, the trail is the same one-sided blur at
//! every corner (the board slid rigidly in its plane), so a fit that looks at the same piece of
//! board around every corner moves every corner by the same board offset, which the view's
//! pose absorbs. `cornerSubPix` in the image does not: its window is a square of pixels that
//! covers a different piece of board at each corner (foreshortened, sheared near the fisheye's
//! rim), and the trail pulls each corner by a different amount, which biases the model.
//!
//! Here each corner's neighbourhood is resampled on a grid of board offsets (squares) through a
//! quadratic map fitted to its 3x3 block of corners, and fitted with a model of the corner seen
//! through the trail: the checker blurred by a Gaussian, integrated over where the board was
//! with weights `exp(-s)` (a first-order lag), `a + b m(g - g0)`. Reconstructions differ in
//! the sign of the trail: a lagged image (E2VID-like) shows where the board was as a fading
//! positive ghost, while a high-pass filter of the events shows the image now minus a lagged
//! one (a negative ghost). So `m` mixes the two: `cos(mix)` of the board now and `sin(mix)` of
//! the lagged board, `mix = pi/2` a pure lag, `-pi/4` a high-pass filter. The trail vector,
//! the mix and the blur are one per image, fitted by Nelder-Mead (argmin) over the interior
//! corners; each corner's `g0`, `a`, `b` by Levenberg-Marquardt. Corners on the grid's edge
//! see the board's white margin through the trail, and are fitted with it.

use anyhow::Result;
use argmin::core::{CostFunction, Executor};
use argmin::solver::neldermead::NelderMead;
use nalgebra::{DMatrix, Point2};
use rayon::prelude::*;

use super::detect::bilinear;
use crate::imageio::GrayImage;

/// Half the patch's side, in squares, and its sample step: the patch must stay within the
/// four squares around the corner (the model knows no more of the board).
const PATCH_SQUARES: f64 = 0.4;
const STEP_SQUARES: f64 = 0.05;
/// The tabulated model covers offsets up to this, squares (the patch plus how far a corner
/// may move), at this step.
const TABLE_SQUARES: f64 = 0.76;
const TABLE_STEP: f64 = 0.02;
/// Farthest a corner may move, squares.
const MAX_MOVE_SQUARES: f64 = 0.35;

/// A board-frame patch around one corner: sample offsets from the corner (squares, along the
/// grid's columns and rows), their grey levels, and the map from offsets to pixels.
struct Patch {
    g: Vec<[f64; 2]>,
    v: Vec<f64>,
    h: LocalMap,
    /// Row and column of the corner in the grid.
    at: (usize, usize),
    interior: bool,
}

impl Patch {
    fn new(
        img: &GrayImage,
        pts: &[Point2<f64>],
        rows: usize,
        cols: usize,
        i: usize,
    ) -> Option<Self> {
        let (r, c) = (i / cols, i % cols);
        let h = LocalMap::fit(pts, rows, cols, r, c)?;
        let n = (PATCH_SQUARES / STEP_SQUARES).round() as i32;
        let (mut g, mut v) = (Vec::new(), Vec::new());
        for y in -n..=n {
            for x in -n..=n {
                let q = [x as f64 * STEP_SQUARES, y as f64 * STEP_SQUARES];
                v.push(bilinear(img, h.at(q))?);
                g.push(q);
            }
        }
        let interior = r > 0 && c > 0 && r + 1 < rows && c + 1 < cols;
        Some(Self {
            g,
            v,
            h,
            at: (r, c),
            interior,
        })
    }

    /// Least-squares fit of `v = a + b m(g - g0)` by Levenberg-Marquardt on `a, b, g0`
    /// from the patch's centre, `model` giving `m` and its gradient at an offset: `(g0, sum
    /// of squared residuals, b)`; an infinite sum where the corner left `MAX_MOVE_SQUARES`.
    fn fit_with(&self, model: &dyn Fn(f64, f64) -> (f64, f64, f64)) -> ([f64; 2], f64, f64) {
        let eval = |g0: [f64; 2]| -> Vec<(f64, f64, f64)> {
            self.g
                .iter()
                .map(|q| model(q[0] - g0[0], q[1] - g0[1]))
                .collect()
        };
        let sse_of = |m: &[(f64, f64, f64)], a: f64, b: f64| -> f64 {
            m.iter()
                .zip(&self.v)
                .map(|(m, v)| (v - a - b * m.0).powi(2))
                .sum()
        };
        let mut g0 = [0.0, 0.0];
        let mut m = eval(g0);
        let (mut a, mut b) = self.linear(&m);
        let mut sse = sse_of(&m, a, b);
        let mut lambda = 1e-3;
        for _ in 0..30 {
            let mut jtj = nalgebra::Matrix4::<f64>::zeros();
            let mut jtr = nalgebra::Vector4::<f64>::zeros();
            for (mm, v) in m.iter().zip(&self.v) {
                let j = nalgebra::Vector4::new(1.0, mm.0, -b * mm.1, -b * mm.2);
                jtj += j * j.transpose();
                jtr += j * (v - a - b * mm.0);
            }
            let mut damped = jtj;
            for k in 0..4 {
                damped[(k, k)] *= 1.0 + lambda;
            }
            let Some(d) = damped.lu().solve(&jtr) else {
                break;
            };
            let cand = [g0[0] + d[2], g0[1] + d[3]];
            if cand[0].hypot(cand[1]) > MAX_MOVE_SQUARES {
                lambda *= 10.0;
                if lambda > 1e6 {
                    return (cand, f64::INFINITY, b);
                }
                continue;
            }
            let cm = eval(cand);
            let (ca, cb) = (a + d[0], b + d[1]);
            let cs = sse_of(&cm, ca, cb);
            if cs >= sse {
                lambda *= 10.0;
                if lambda > 1e6 {
                    break;
                }
                continue;
            }
            let small = d[2].hypot(d[3]) < 1e-5;
            (g0, m, a, b, sse) = (cand, cm, ca, cb, cs);
            lambda = (lambda / 3.0).max(1e-7);
            if small {
                break;
            }
        }
        (g0, sse, b)
    }

    /// [`Self::fit_with`] on the tabulated corner.
    fn fit(&self, t: &Template) -> ([f64; 2], f64, f64) {
        self.fit_with(&|x, y| t.at(x, y))
    }

    /// The best `a, b` of `v = a + b m` for model values `m`.
    fn linear(&self, m: &[(f64, f64, f64)]) -> (f64, f64) {
        let n = self.g.len() as f64;
        let (mut sm, mut sv, mut smm, mut smv) = (0.0, 0.0, 0.0, 0.0);
        for (m, v) in m.iter().zip(&self.v) {
            let m = m.0;
            sm += m;
            sv += v;
            smm += m * m;
            smv += m * v;
        }
        let det = n * smm - sm * sm;
        if det.abs() < 1e-12 {
            return (sv / n, 0.0);
        }
        let b = (n * smv - sm * sv) / det;
        ((sv - b * sm) / n, b)
    }
}

/// The checker's square wave along one axis (+1 on (0, 1), period 2) blurred by a Gaussian
/// of `sigma` squares, with its derivative, tabulated over one period.
struct Wave {
    sigma: f64,
    v: Vec<[f64; 2]>,
}

const WAVE_STEPS: usize = 4000;

fn gauss_cdf(z: f64) -> f64 {
    0.5 * (1.0 + libm::erf(z / std::f64::consts::SQRT_2))
}

fn gauss_pdf(z: f64) -> f64 {
    (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt()
}

impl Wave {
    fn new(sigma: f64) -> Self {
        let sigma = sigma.max(1e-3);
        let v = (0..=WAVE_STEPS)
            .map(|k| {
                let x = 2.0 * k as f64 / WAVE_STEPS as f64;
                let m0 = x.floor() as i64;
                let mut out = [0.0, 0.0];
                for m in m0 - 4..=m0 + 4 {
                    let sign = if m.rem_euclid(2) == 0 { 1.0 } else { -1.0 };
                    let (z0, z1) = ((x - m as f64) / sigma, (x - m as f64 - 1.0) / sigma);
                    out[0] += sign * (gauss_cdf(z0) - gauss_cdf(z1));
                    out[1] += sign * (gauss_pdf(z0) - gauss_pdf(z1)) / sigma;
                }
                out
            })
            .collect();
        Self { sigma, v }
    }

    /// The blurred wave and its derivative at `x`, squares.
    fn at(&self, x: f64) -> (f64, f64) {
        let u = x.rem_euclid(2.0) * WAVE_STEPS as f64 / 2.0;
        let k = (u as usize).min(WAVE_STEPS - 1);
        let f = u - k as f64;
        let (a, b) = (self.v[k], self.v[k + 1]);
        (a[0] * (1.0 - f) + b[0] * f, a[1] * (1.0 - f) + b[1] * f)
    }

    /// The blurred indicator of `[lo, hi]` at `x`, with its derivative.
    fn inside(&self, x: f64, lo: f64, hi: f64) -> (f64, f64) {
        let (z0, z1) = ((x - lo) / self.sigma, (x - hi) / self.sigma);
        (
            gauss_cdf(z0) - gauss_cdf(z1),
            (gauss_pdf(z0) - gauss_pdf(z1)) / self.sigma,
        )
    }
}

/// Trail weights `(s, q)`: the board was at offset `s w` from where it is now with weight
/// `q`: `sin(mix)` times `exp(-s)` integrated over steps of at most 0.05 squares of motion to
/// `s = 6` (summing to 1), plus `cos(mix)` at `s = 0` (the board now).
fn trail_weights(w: [f64; 2], mix: f64) -> Vec<(f64, f64)> {
    let len = w[0].hypot(w[1]);
    if len < 1e-4 {
        return vec![(0.0, 1.0)];
    }
    let steps = ((6.0 * len / 0.05).ceil() as usize).clamp(1, 400);
    let ds = 6.0 / steps as f64;
    let raw: Vec<(f64, f64)> = (0..steps)
        .map(|k| {
            let s = (k as f64 + 0.5) * ds;
            (s, (-(k as f64) * ds).exp() - (-(k as f64 + 1.0) * ds).exp())
        })
        .collect();
    let total: f64 = raw.iter().map(|r| r.1).sum();
    let (now, lag) = (mix.cos(), mix.sin());
    let lagged = raw.into_iter().map(|(s, q)| (s, lag * q / total));
    if now.abs() < 1e-12 {
        lagged.collect()
    } else {
        std::iter::once((0.0, now)).chain(lagged).collect()
    }
}

/// The whole board seen through the trail, about inner corner `(col, row)`: squares of
/// alternating colour (`kappa` = +1 where the square after corner 0 along both axes is
/// white) inside `cols + 1` by `rows + 1` squares, white outside when `margin` is set (a
/// whole board: its white border), the same checker continued otherwise (a part). Value and
/// gradient at an offset from the corner, squares.
struct BoardModel<'a> {
    wave: &'a Wave,
    trail: &'a [(f64, f64)],
    w: [f64; 2],
    corner: [f64; 2],
    size: [f64; 2],
    margin: bool,
    kappa: f64,
}

impl BoardModel<'_> {
    fn at(&self, gx: f64, gy: f64) -> (f64, f64, f64) {
        let mut out = (0.0, 0.0, 0.0);
        for (s, q) in self.trail {
            let (x, y) = (
                self.corner[0] + gx + s * self.w[0],
                self.corner[1] + gy + s * self.w[1],
            );
            let ((bx, dbx), (by, dby)) = (self.wave.at(x), self.wave.at(y));
            let near = |v: f64, hi: f64| {
                v < -1.0 + 6.0 * self.wave.sigma || v > hi - 6.0 * self.wave.sigma
            };
            let (p, px, py) = if self.margin && (near(x, self.size[0]) || near(y, self.size[1])) {
                let (mx, dmx) = self.wave.inside(x, -1.0, self.size[0]);
                let (my, dmy) = self.wave.inside(y, -1.0, self.size[1]);
                let m = mx * my;
                let c = self.kappa * bx * by;
                (
                    m * c + 1.0 - m,
                    dmx * my * (c - 1.0) + m * self.kappa * dbx * by,
                    mx * dmy * (c - 1.0) + m * self.kappa * bx * dby,
                )
            } else {
                (
                    self.kappa * bx * by,
                    self.kappa * dbx * by,
                    self.kappa * bx * dby,
                )
            };
            out.0 += q * p;
            out.1 += q * px;
            out.2 += q * py;
        }
        out
    }
}

/// A checker corner at the origin (white where both offsets have the same sign, the checker
/// continued without end), blurred by `sigma` squares and integrated along the trail `w`,
/// tabulated with its gradient: fast enough to evaluate for every trail the Nelder-Mead fit
/// tries.
struct Template {
    n: usize,
    t: Vec<[f64; 3]>,
}

impl Template {
    fn new(w: [f64; 2], sigma: f64, mix: f64) -> Self {
        let wave = Wave::new(sigma);
        let trail = trail_weights(w, mix);
        let model = BoardModel {
            wave: &wave,
            trail: &trail,
            w,
            corner: [0.0, 0.0],
            size: [0.0, 0.0],
            margin: false,
            kappa: 1.0,
        };
        let n = (2.0 * TABLE_SQUARES / TABLE_STEP).round() as usize + 1;
        let t = (0..n * n)
            .into_par_iter()
            .map(|k| {
                let (x, y) = (
                    -TABLE_SQUARES + (k % n) as f64 * TABLE_STEP,
                    -TABLE_SQUARES + (k / n) as f64 * TABLE_STEP,
                );
                let (v, gx, gy) = model.at(x, y);
                [v, gx, gy]
            })
            .collect();
        Self { n, t }
    }

    /// The model and its gradient at offset `(x, y)`, squares (clamped to the table).
    fn at(&self, x: f64, y: f64) -> (f64, f64, f64) {
        let n = self.n;
        let u = ((x + TABLE_SQUARES) / TABLE_STEP).clamp(0.0, (n - 1) as f64 - 1e-9);
        let v = ((y + TABLE_SQUARES) / TABLE_STEP).clamp(0.0, (n - 1) as f64 - 1e-9);
        let (i, j) = (u as usize, v as usize);
        let (fx, fy) = (u - i as f64, v - j as f64);
        let p = |a: usize, b: usize| &self.t[b * n + a];
        let mut out = [0.0; 3];
        for (k, o) in out.iter_mut().enumerate() {
            *o = (1.0 - fy) * ((1.0 - fx) * p(i, j)[k] + fx * p(i + 1, j)[k])
                + fy * ((1.0 - fx) * p(i, j + 1)[k] + fx * p(i + 1, j + 1)[k]);
        }
        (out[0], out[1], out[2])
    }
}

/// What [`refine_with_trail`] found: the trail `w` (squares per unit of the lag's time
/// constant, along the grid's columns and rows) and the blur, squares.
#[derive(Debug, Clone, Copy)]
pub struct Trail {
    /// Where the board was, per unit of the lag's time constant, squares (columns, rows).
    pub w: [f64; 2],
    /// The Gaussian blur besides the trail, squares.
    pub sigma: f64,
    /// How the image mixes the board now and the lagged board ([`trail_weights`]), radians:
    /// pi/2 for a lagged image, -pi/4 for the image now minus a lagged one.
    pub mix: f64,
}

/// Each corner of a `rows x cols` grid fitted on a board-frame patch with a model of a checker
/// corner that trails along the motion; the trail, the mix and the blur are one per image,
/// fitted by Nelder-Mead over the interior corners, the mix only where `mix` does not give it
/// (one reconstruction made every frame of a set). `whole`: the grid is the whole board, so
/// its outer squares border the white margin (a part's grid continues into more squares). A
/// corner whose patch leaves the image or whose fit fails keeps its position. `None` for the
/// trail where fewer than 3 interior corners have a patch inside the image.
pub fn refine_with_trail(
    img: &GrayImage,
    pts: &[Point2<f64>],
    rows: usize,
    cols: usize,
    whole: bool,
    mix: Option<f64>,
) -> Result<(Vec<Point2<f64>>, Option<Trail>)> {
    let mut out = pts.to_vec();
    if rows < 3 || cols < 3 || pts.len() != rows * cols {
        return Ok((out, None));
    }
    let patches: Vec<Option<Patch>> = (0..pts.len())
        .map(|i| Patch::new(img, pts, rows, cols, i))
        .collect();
    let fitting: Vec<&Patch> = patches.iter().flatten().filter(|p| p.interior).collect();
    if fitting.len() < 3 {
        return Ok((out, None));
    }
    let found = fit_trail(&fitting, mix.map(mix_of))?;
    let t = Template::new(found.w, found.sigma, found.mix);
    // Which colour the squares are: the tabulated corner is white where both offsets have the
    // same sign, so its contrast is positive at the interior corners of one parity.
    let parity_sign = |p: &Patch| {
        if (p.at.0 + p.at.1).is_multiple_of(2) {
            1.0
        } else {
            -1.0
        }
    };
    // The interior corners' fits with the tabulated corner serve both the colours and the
    // corners themselves: the margin is two squares away, where the trail's weight is spent.
    let tabulated: Vec<Option<([f64; 2], f64, f64)>> = patches
        .par_iter()
        .map(|p| p.as_ref().filter(|p| p.interior).map(|p| p.fit(&t)))
        .collect();
    let parity: f64 = patches
        .iter()
        .zip(&tabulated)
        .filter_map(|(p, f)| Some((p.as_ref()?, (*f)?)))
        .filter(|(_, (_, sse, _))| sse.is_finite())
        .map(|(p, (_, _, b))| parity_sign(p) * b)
        .sum();
    let kappa = if parity >= 0.0 { 1.0 } else { -1.0 };
    let wave = Wave::new(found.sigma);
    let weights = trail_weights(found.w, found.mix);
    let moved: Vec<Option<Point2<f64>>> = patches
        .par_iter()
        .zip(&tabulated)
        .map(|(p, tab)| {
            let p = p.as_ref()?;
            if let Some((g0, sse, b)) = *tab {
                return (sse.is_finite() && b * parity_sign(p) * kappa > 0.0).then(|| p.h.at(g0));
            }
            let model = BoardModel {
                wave: &wave,
                trail: &weights,
                w: found.w,
                corner: [p.at.1 as f64, p.at.0 as f64],
                size: [cols as f64, rows as f64],
                margin: whole,
                kappa,
            };
            let (g0, sse, b) = p.fit_with(&|x, y| model.at(x, y));
            (sse.is_finite() && b > 0.0).then(|| p.h.at(g0))
        })
        .collect();
    for (c, m) in out.iter_mut().zip(moved) {
        if let Some(m) = m {
            *c = m;
        }
    }
    Ok((out, Some(found)))
}

/// Nelder-Mead's objective for the trail, `q = [w_x, w_y, ln sigma, mix]` (without the mix
/// where it is `fixed`): the sum over the interior corners of each one's least squares with the
/// corner tabulated for that trail.
struct TrailCost<'a> {
    patches: &'a [&'a Patch],
    fixed: Option<f64>,
}

impl CostFunction for TrailCost<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, q: &Self::Param) -> std::result::Result<f64, argmin::core::Error> {
        let sigma = q[2].exp().clamp(0.005, 0.3);
        let t = Template::new(
            [q[0], q[1]],
            sigma,
            self.fixed.unwrap_or_else(|| mix_of(q[3])),
        );
        Ok(self
            .patches
            .par_iter()
            .map(|p| {
                let (_, sse, _) = p.fit(&t);
                if sse.is_finite() { sse } else { 1e30 }
            })
            .sum())
    }
}

/// The mix as fitted, kept to `[-1.2, pi/2]`: from a little past a high-pass filter's (-pi/4;
/// frames of a slide that slows to a stop fit there, their recent positions weighing as much
/// as the board now) to a lag's. Further, the lagged board would outweigh the board now with
/// the opposite sign: an inverted image, which flips the squares' colours the corners are
/// told apart by.
fn mix_of(q: f64) -> f64 {
    q.clamp(-1.2, std::f64::consts::FRAC_PI_2)
}

fn fit_trail(patches: &[&Patch], fixed: Option<f64>) -> Result<Trail> {
    let cost = TrailCost { patches, fixed };
    // The trail's sign matters little to a fit that starts without one (a corner moved by the
    // trail's length explains most of the image either way), so the fit starts from the best
    // of eight directions and no trail, for a lag and for a high-pass filter.
    let sigma = (0.06f64).ln();
    let (lag, high_pass) = (std::f64::consts::FRAC_PI_2, -std::f64::consts::FRAC_PI_4);
    let mixes: Vec<f64> = fixed.map_or(vec![lag, high_pass], |m| vec![m]);
    let with_mix = |mut q: Vec<f64>, mix: f64| {
        if fixed.is_none() {
            q.push(mix);
        }
        q
    };
    let mut s = with_mix(vec![0.0, 0.0, sigma], mixes[0]);
    let mut best = cost.cost(&s)?;
    for &mix in &mixes {
        for k in 0..8 {
            let a = std::f64::consts::TAU * k as f64 / 8.0;
            let q = with_mix(vec![0.15 * a.cos(), 0.15 * a.sin(), sigma], mix);
            let c = cost.cost(&q)?;
            if c < best {
                (best, s) = (c, q);
            }
        }
    }
    let mut simplex = vec![s.clone()];
    // The mix's step points inwards from whichever end the search started at.
    let step_mix = if s.get(3).is_some_and(|&m| m > 0.0) {
        -0.3
    } else {
        0.3
    };
    for (i, d) in [0.06, 0.06, 0.4, step_mix].iter().take(s.len()).enumerate() {
        let mut v = s.clone();
        v[i] += d;
        simplex.push(v);
    }
    let solver = NelderMead::new(simplex).with_sd_tolerance(1e-6)?;
    let res = Executor::new(cost, solver)
        .configure(|st| st.max_iters(80))
        .run()
        .map_err(|e| anyhow::anyhow!("trail fit failed: {e}"))?;
    let q = res.state().best_param.clone().unwrap_or(s);
    Ok(Trail {
        w: [q[0], q[1]],
        sigma: q[2].exp().clamp(0.005, 0.3),
        mix: fixed.unwrap_or_else(|| mix_of(q[3])),
    })
}

/// The map from grid offsets `(dc, dr)` about a corner to pixels: a quadratic in the offsets
/// per pixel axis, fitted to the 3x3 block of corners around it (shifted inwards on the grid's
/// edges). Second order follows both the perspective and the fisheye's bending of the grid
/// lines over the patch, which a homography does not.
#[derive(Debug, Clone, Copy)]
struct LocalMap {
    cx: [f64; 6],
    cy: [f64; 6],
}

/// The quadratic's terms at a grid offset: `1, x, y, x^2, xy, y^2`.
fn monomials(g: [f64; 2]) -> [f64; 6] {
    let (x, y) = (g[0], g[1]);
    [1.0, x, y, x * x, x * y, y * y]
}

impl LocalMap {
    /// Fitted to the 3x3 block about corner `(r, c)` of a grid of at least 3x3 corners.
    fn fit(pts: &[Point2<f64>], rows: usize, cols: usize, r: usize, c: usize) -> Option<Self> {
        let span = |k: usize, n: usize| {
            let lo = k.saturating_sub(1).min(n.saturating_sub(3));
            lo..(lo + 3).min(n)
        };
        let (mut terms, mut bx, mut by) = (Vec::new(), Vec::new(), Vec::new());
        for rr in span(r, rows) {
            for cc in span(c, cols) {
                terms.extend(monomials([cc as f64 - c as f64, rr as f64 - r as f64]));
                let p = pts[rr * cols + cc];
                bx.push(p.x);
                by.push(p.y);
            }
        }
        let svd = DMatrix::from_row_slice(bx.len(), 6, &terms).svd(true, true);
        let sx = svd.solve(&nalgebra::DVector::from_vec(bx), 1e-9).ok()?;
        let sy = svd.solve(&nalgebra::DVector::from_vec(by), 1e-9).ok()?;
        let mut cx = [0.0; 6];
        let mut cy = [0.0; 6];
        cx.copy_from_slice(sx.as_slice());
        cy.copy_from_slice(sy.as_slice());
        Some(Self { cx, cy })
    }

    fn at(&self, g: [f64; 2]) -> Point2<f64> {
        let m = monomials(g);
        let dot = |c: &[f64; 6]| c.iter().zip(&m).map(|(a, b)| a * b).sum::<f64>();
        Point2::new(dot(&self.cx), dot(&self.cy))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A whole board's log intensity at board offset `(gx, gy)` (squares from inner corner 0):
    /// checker squares, the white margin, a grey background beyond.
    fn log_board(gx: f64, gy: f64, rows: usize, cols: usize) -> f64 {
        let (white, black, background) = (0.85f64.ln(), 0.08f64.ln(), 0.3f64.ln());
        let (lo, hi_x, hi_y) = (-1.0, cols as f64, rows as f64);
        let m = 0.6;
        if gx < lo - m || gx > hi_x + m || gy < lo - m || gy > hi_y + m {
            background
        } else if gx < lo
            || gx > hi_x
            || gy < lo
            || gy > hi_y
            || (gx.floor() + gy.floor()) as i64 % 2 == 0
        {
            white
        } else {
            black
        }
    }

    /// A frame of a high-pass filter of events (Scheerlinck et al.): the sum over time of each
    /// step's change of log intensity, weighted by `exp(-(T - t) / tau)`, for a board slid by
    /// `slide` squares along a minimum-jerk path in one second, after a hold of 0.3 s; the
    /// board appeared before the hold. Pixels: 3 x 3 samples each; returns the image and the
    /// inner corners where the slide ended.
    fn high_pass_frame(slide: [f64; 2]) -> (GrayImage, Vec<Point2<f64>>, usize, usize) {
        let (rows, cols, sq, w, h) = (5usize, 6usize, 22.0, 240usize, 200usize);
        let origin = [58.3, 51.7];
        let tau = 0.5;
        let steps = 80;
        let at = |s: f64| {
            let m = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
            [slide[0] * m, slide[1] * m]
        };
        let render = |off: [f64; 2]| -> Vec<f64> {
            let mut img = vec![0.0; w * h];
            for (k, v) in img.iter_mut().enumerate() {
                let (x, y) = ((k % w) as f64, (k / w) as f64);
                let mut sum = 0.0;
                for a in 0..3 {
                    for b in 0..3 {
                        let gx = (x + (a as f64 - 1.0) / 3.0 - origin[0]) / sq - off[0];
                        let gy = (y + (b as f64 - 1.0) / 3.0 - origin[1]) / sq - off[1];
                        sum += log_board(gx, gy, rows, cols);
                    }
                }
                *v = sum / 9.0;
            }
            img
        };
        let background = vec![0.3f64.ln(); w * h];
        let mut prev = background;
        let mut est = vec![0.0; w * h];
        // (time before the frame, board offset): the hold, then the slide's steps.
        let times = std::iter::once((1.3, at(0.0))).chain((1..=steps).map(|k| {
            let s = k as f64 / steps as f64;
            (1.0 - s, at(s))
        }));
        for (age, off) in times {
            let now = render(off);
            let weight = (-age / tau).exp();
            for ((e, n), p) in est.iter_mut().zip(&now).zip(&prev) {
                *e += weight * (n - p);
            }
            prev = now;
        }
        let peak = est.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let data = est
            .iter()
            .map(|v| (128.0 + 120.0 * v / peak).round().clamp(0.0, 255.0) as u8)
            .collect();
        let end = at(1.0);
        let corners = (0..rows * cols)
            .map(|i| {
                let (r, c) = ((i / cols) as f64, (i % cols) as f64);
                Point2::new(origin[0] + (c + end[0]) * sq, origin[1] + (r + end[1]) * sq)
            })
            .collect();
        let img = GrayImage {
            width: w as u32,
            height: h as u32,
            data,
        };
        (img, corners, rows, cols)
    }

    fn mean_error(a: &[Point2<f64>], b: &[Point2<f64>]) -> f64 {
        a.iter().zip(b).map(|(p, q)| (p - q).norm()).sum::<f64>() / a.len() as f64
    }

    #[test]
    fn the_mix_fits_a_high_pass_frame_that_a_lag_does_not() {
        let (img, truth, rows, cols) = high_pass_frame([0.45, 0.25]);
        // The detector's corners: off by up to 0.4 px.
        let start: Vec<Point2<f64>> = truth
            .iter()
            .enumerate()
            .map(|(i, p)| {
                p + nalgebra::Vector2::new(0.4 * (i as f64).sin(), 0.3 * (i as f64).cos())
            })
            .collect();
        let (free, t) = refine_with_trail(&img, &start, rows, cols, true, None).unwrap();
        let t = t.unwrap();
        let (lag, _) = refine_with_trail(
            &img,
            &start,
            rows,
            cols,
            true,
            Some(std::f64::consts::FRAC_PI_2),
        )
        .unwrap();
        let (e_free, e_lag) = (mean_error(&free, &truth), mean_error(&lag, &truth));
        eprintln!("trail {t:?}: mean error {e_free:.3} px with the mix, {e_lag:.3} px with a lag");
        assert!(t.mix < 0.0, "a high-pass frame fitted as {t:?}");
        assert!(e_free < 0.1, "{e_free}");
        assert!(e_lag > 2.0 * e_free, "{e_lag} against {e_free}");
    }
}
