//! Step 2: the board's affine image motion in a window, by contrast maximisation (argmin's
//! L-BFGS on the spline-vote contrast, from the best of a grid of translations).

use anyhow::Result;
use argmin::core::{CostFunction, Executor, Gradient};
use argmin::solver::linesearch::BacktrackingLineSearch;
use argmin::solver::linesearch::condition::ArmijoCondition;
use argmin::solver::quasinewton::LBFGS;

use super::*;

/// Flow at `(x, y)`: `p = [vx, vy, a11, a12, a21, a22]`, the affine part per 100 px.
#[inline]
pub(crate) fn flow(p: &[f64], c: [f32; 2], x: f32, y: f32) -> (f32, f32) {
    let (dx, dy) = ((x - c[0]) * 0.01, (y - c[1]) * 0.01);
    let a = |i: usize| p.get(i).copied().unwrap_or(0.0) as f32;
    (a(0) + a(2) * dx + a(3) * dy, a(1) + a(4) * dx + a(5) * dy)
}

/// Image of warped events (bilinear votes) on a `w x h` grid; `signed` weights by polarity.
pub(crate) fn warped_image(
    win: &Windowed,
    p: &[f64],
    w: usize,
    h: usize,
    signed: bool,
    step: usize,
) -> Vec<f32> {
    let mut img = vec![0f32; w * h];
    for e in win.ev.iter().step_by(step.max(1)) {
        let (vx, vy) = flow(p, win.centre, e[0], e[1]);
        let wt = if signed { e[3] } else { 1.0 };
        vote(&mut img, w, h, e[0] - vx * e[2], e[1] - vy * e[2], wt);
    }
    img
}

/// Add `wt` at `(x, y)` of a `w x h` image, shared bilinearly among the four nearest pixels;
/// `false` (nothing added) outside. The four adds go to two row slices, so that they need no
/// further bounds checks: this is the inner loop of the contrast's every evaluation.
#[inline(always)]
pub(crate) fn vote(img: &mut [f32], w: usize, h: usize, x: f32, y: f32, wt: f32) -> bool {
    if !(x >= 0.0 && y >= 0.0 && x < (w - 1) as f32 && y < (h - 1) as f32) {
        return false;
    }
    let (x0, y0) = (x as usize, y as usize);
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let (r0, r1) = img[y0 * w + x0..].split_at_mut(w);
    r0[0] += wt * (1.0 - fx) * (1.0 - fy);
    r0[1] += wt * fx * (1.0 - fy);
    r1[0] += wt * (1.0 - fx) * fy;
    r1[1] += wt * fx * fy;
    true
}

/// The contrast of the warped-event image, negated for minimisation: the sum of squared
/// votes per event, on a crop around the events. (The variance over any region that holds
/// every vote differs from it by constants: the votes' sum does not depend on the flow.)
/// The grid search of [`estimate_flow`] evaluates it 289 times per image, so the events it
/// uses are copied once with their offsets from the flow's centre, and one image buffer is
/// reused.
pub(crate) struct Contrast {
    /// Per event: `x, y` in the crop, `t` (as in [`Windowed`]) and `(x, y)` minus the flow's
    /// centre, per 100 px (the affine part's unit, [`flow`]).
    pub(crate) ev: Vec<[f32; 5]>,
    /// The crop's size, pixels.
    pub(crate) cw: usize,
    pub(crate) ch: usize,
    pub(crate) img: std::cell::RefCell<Vec<f32>>,
}

/// Every `step`-th event of `win` for a contrast: `x, y` in a crop holding them all with
/// `margin` pixels around, `t`, and `(x, y)` minus the flow's centre per 100 px; and the
/// crop's size.
pub(crate) fn crop_events(
    win: &Windowed,
    step: usize,
    margin: f32,
) -> (Vec<[f32; 5]>, usize, usize) {
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    let c = win.centre;
    let ev: Vec<[f32; 5]> = win
        .ev
        .iter()
        .step_by(step)
        .map(|e| {
            x0 = x0.min(e[0]);
            y0 = y0.min(e[1]);
            x1 = x1.max(e[0]);
            y1 = y1.max(e[1]);
            [e[0], e[1], e[2], (e[0] - c[0]) * 0.01, (e[1] - c[1]) * 0.01]
        })
        .collect();
    let (x0, y0) = ((x0 - margin).floor(), (y0 - margin).floor());
    let cw = (x1 + margin - x0).ceil().max(2.0) as usize + 2;
    let ch = (y1 + margin - y0).ceil().max(2.0) as usize + 2;
    let ev = ev
        .into_iter()
        .map(|e| [e[0] - x0, e[1] - y0, e[2], e[3], e[4]])
        .collect();
    (ev, cw, ch)
}

impl Contrast {
    pub(crate) fn new(win: &Windowed, step: usize, margin: f32) -> Self {
        let (ev, cw, ch) = crop_events(win, step, margin);
        Self {
            ev,
            cw,
            ch,
            img: std::cell::RefCell::new(vec![0f32; cw * ch]),
        }
    }
}

impl CostFunction for Contrast {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Self::Param) -> std::result::Result<f64, argmin::core::Error> {
        let (cw, ch) = (self.cw, self.ch);
        let mut guard = self.img.borrow_mut();
        let img = guard.as_mut_slice();
        img.fill(0.0);
        let a = |i: usize| p.get(i).copied().unwrap_or(0.0) as f32;
        let (a0, a1, a2, a3, a4, a5) = (a(0), a(1), a(2), a(3), a(4), a(5));
        let mut n = 0usize;
        for e in &self.ev {
            // The flow of [`flow`], on the offsets computed once.
            let (vx, vy) = (a0 + a2 * e[3] + a3 * e[4], a1 + a4 * e[3] + a5 * e[4]);
            let (x, y) = (e[0] - vx * e[2], e[1] - vy * e[2]);
            n += usize::from(vote(img, cw, ch, x, y, 1.0));
        }
        // Eight sums side by side: one chain of dependent adds would wait on itself.
        let mut acc = [0f64; 8];
        let chunks = img.chunks_exact(8);
        let rest: f64 = chunks.remainder().iter().map(|&v| (v * v) as f64).sum();
        for c in chunks {
            for k in 0..8 {
                acc[k] += (c[k] * c[k]) as f64;
            }
        }
        let s2 = acc.iter().sum::<f64>() + rest;
        Ok(-s2 / n.max(1) as f64)
    }
}

/// The quadratic B-spline's weights for the three pixels nearest `x` (the first is
/// `round(x) - 1`) and their derivatives along `x`. Votes spread by it make the contrast
/// continuously differentiable in the flow (bilinear votes leave kinks wherever an event
/// crosses a pixel boundary), so a gradient method can fit it to convergence.
#[inline(always)]
pub(crate) fn spline_weights(x: f32) -> (usize, [f32; 3], [f32; 3]) {
    // `x >= 1` here, so truncation rounds (and needs no call to `roundf`).
    let i = (x + 0.5) as usize;
    let t = x - i as f32;
    let (a, b) = (0.5 - t, 0.5 + t);
    (
        i - 1,
        [0.5 * a * a, 0.75 - t * t, 0.5 * b * b],
        [-a, -2.0 * t, b],
    )
}

/// The contrast of [`Contrast`] with spline votes ([`spline_weights`]), as a function of the
/// flow's displacement over the half window (pixels, so that every parameter has the same
/// unit), with its exact gradient for L-BFGS.
pub(crate) struct SmoothContrast {
    /// Per event: `x, y` in the crop, time as a fraction of the half window, and `(x, y)`
    /// minus the flow's centre per 100 px.
    pub(crate) ev: Vec<[f32; 5]>,
    pub(crate) cw: usize,
    pub(crate) ch: usize,
    /// The last point evaluated, `(parameters, image, cost, gradient)`: the line search asks
    /// for the cost and then the gradient at the same point.
    #[allow(clippy::type_complexity)]
    pub(crate) cache: std::cell::RefCell<(Vec<f64>, Vec<f32>, f64, Vec<f64>)>,
}

impl SmoothContrast {
    pub(crate) fn new(win: &Windowed, step: usize, margin: f32, half_ms: f64) -> Self {
        let (mut ev, cw, ch) = crop_events(win, step, margin);
        let inv = (1.0 / half_ms.max(1e-6)) as f32;
        ev.iter_mut().for_each(|e| e[2] *= inv);
        Self {
            ev,
            cw,
            ch,
            cache: std::cell::RefCell::new((Vec::new(), vec![0f32; cw * ch], 0.0, Vec::new())),
        }
    }

    /// Where event `e` lands under the displacement `q`: the spline's first pixel and
    /// weights along x and y, or `None` outside the crop.
    #[inline(always)]
    pub(crate) fn land(&self, q: &[f32; 6], e: &[f32; 5]) -> Option<(usize, [[f32; 3]; 4])> {
        let (dx, dy) = (
            q[0] + q[2] * e[3] + q[3] * e[4],
            q[1] + q[4] * e[3] + q[5] * e[4],
        );
        let (x, y) = (e[0] - dx * e[2], e[1] - dy * e[2]);
        if !(x >= 1.0 && y >= 1.0 && x < (self.cw - 2) as f32 && y < (self.ch - 2) as f32) {
            return None;
        }
        let (ix, wx, gx) = spline_weights(x);
        let (iy, wy, gy) = spline_weights(y);
        Some((iy * self.cw + ix, [wx, gx, wy, gy]))
    }

    /// The cost and gradient at `q`, from the cache where `q` was the last point evaluated.
    /// One pass votes the image; a second reads each event's pixels back, which gives both
    /// the gradient and the sum of squares (`sum I^2 = sum over events of sum w I`).
    pub(crate) fn evaluate(&self, q: &[f64]) -> (f64, Vec<f64>) {
        let mut cache = self.cache.borrow_mut();
        if cache.0.as_slice() == q {
            return (cache.2, cache.3.clone());
        }
        let qf = params6(q);
        let w = self.cw;
        let img = &mut cache.1;
        img.fill(0.0);
        for e in &self.ev {
            if let Some((i, [wx, _, wy, _])) = self.land(&qf, e) {
                for (r, wyr) in wy.iter().enumerate() {
                    let row = &mut img[i + r * w..i + r * w + 3];
                    for (v, wxc) in row.iter_mut().zip(&wx) {
                        *v += wyr * wxc;
                    }
                }
            }
        }
        // d(sum I^2)/d(landing point) = 2 sum over the event's pixels of I times the
        // weight's derivative; the landing point moves by -tau (1, dx, dy) per parameter.
        let (mut s2, mut g) = (0f64, [0f64; 6]);
        for e in &self.ev {
            if let Some((i, [wx, gx, wy, gy])) = self.land(&qf, e) {
                let (mut sv, mut sx, mut sy) = (0f32, 0f32, 0f32);
                for r in 0..3 {
                    let row = &img[i + r * w..i + r * w + 3];
                    let (mut a, mut b) = (0f32, 0f32);
                    for k in 0..3 {
                        a += row[k] * wx[k];
                        b += row[k] * gx[k];
                    }
                    sv += a * wy[r];
                    sx += b * wy[r];
                    sy += a * gy[r];
                }
                s2 += sv as f64;
                let (sx, sy) = ((sx * e[2]) as f64, (sy * e[2]) as f64);
                let (dx, dy) = (e[3] as f64, e[4] as f64);
                g[0] += sx;
                g[2] += sx * dx;
                g[3] += sx * dy;
                g[1] += sy;
                g[4] += sy * dx;
                g[5] += sy * dy;
            }
        }
        // cost = -sum I^2 / n and d(landing)/dq = -tau (..): the gradient's signs cancel.
        let n = self.ev.len().max(1) as f64;
        let grad: Vec<f64> = g.iter().take(q.len()).map(|v| v * 2.0 / n).collect();
        cache.0 = q.to_vec();
        cache.2 = -s2 / n;
        cache.3 = grad.clone();
        (cache.2, grad)
    }
}

pub(crate) fn params6(q: &[f64]) -> [f32; 6] {
    std::array::from_fn(|i| q.get(i).copied().unwrap_or(0.0) as f32)
}

impl CostFunction for SmoothContrast {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, q: &Self::Param) -> std::result::Result<f64, argmin::core::Error> {
        Ok(self.evaluate(q).0)
    }
}

impl Gradient for SmoothContrast {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, q: &Self::Param) -> std::result::Result<Vec<f64>, argmin::core::Error> {
        Ok(self.evaluate(q).1)
    }
}

/// Fits `problem` by L-BFGS from `start`: at most `iters` iterations, stopping where the
/// cost changes by less than 1e-8 (about 1e-9 of its value; closer than that the votes'
/// single-precision sums decide the steps). Where the line search fails, the best point
/// reached so far.
pub(crate) fn lbfgs(problem: SmoothContrast, start: Vec<f64>, iters: u64) -> Result<Vec<f64>> {
    // Backtracking from the quasi-Newton step: More-Thuente's bracketing took about 2.5
    // times the evaluations for the same fits.
    let ls = BacktrackingLineSearch::new(ArmijoCondition::new(1e-4)?).rho(0.5)?;
    let solver = LBFGS::new(ls, 6)
        .with_tolerance_grad(1e-7)?
        .with_tolerance_cost(1e-8)?;
    match Executor::new(problem, solver)
        .configure(|s| s.param(start.clone()).max_iters(iters))
        .run()
    {
        Ok(res) => Ok(res.state().best_param.clone().unwrap_or(start)),
        Err(_) => Ok(start),
    }
}

/// The events of a window that lie where events are dense (the board's edges), for the flow
/// fit: isolated background events add nothing to the contrast but widen its crop.
pub(crate) fn dense_events(win: &Windowed, w: usize, h: usize) -> Windowed {
    let mut count = vec![0f32; w * h];
    let at = |e: &[f32; 4]| {
        let (x, y) = (
            e[0].round().clamp(0.0, (w - 1) as f32),
            e[1].round().clamp(0.0, (h - 1) as f32),
        );
        y as usize * w + x as usize
    };
    for e in &win.ev {
        count[at(e)] += 1.0;
    }
    let boxed = box_sum(&count, w, h, 2);
    // Background alone: the window's events spread evenly would put this many in a 5x5 box.
    let even = 25.0 * win.ev.len() as f32 / (w * h) as f32;
    let thr = (4.0 * even).max(3.0);
    let ev: Vec<[f32; 4]> = win
        .ev
        .iter()
        .filter(|e| boxed[at(e)] >= thr)
        .copied()
        .collect();
    if ev.len() < 200 {
        return Windowed {
            ev: win.ev.clone(),
            centre: win.centre,
            corrected: Vec::new(),
        };
    }
    Windowed {
        ev,
        centre: win.centre,
        corrected: Vec::new(),
    }
}

/// The affine flow of a window's events by contrast maximisation: L-BFGS on the spline-vote
/// contrast ([`SmoothContrast`], at most 20 k events), from the best of a grid of
/// translations up to 20 px over the half window (bilinear votes, 8 k events), or from
/// `warm` (a fit of an overlapping window: the flow in pixels per millisecond does not depend
/// on the window's length).
pub(crate) fn estimate_flow(
    win: &Windowed,
    half_ms: f64,
    warm: Option<&[f64]>,
) -> Result<Vec<f64>> {
    let start = match warm {
        Some(p) => p.to_vec(),
        None => {
            let (vmax, k) = (20.0 / half_ms.max(1e-3), 8);
            let coarse = Contrast::new(win, (win.ev.len() / 8_000).max(1), 25.0);
            let mut best = (f64::INFINITY, [0.0, 0.0]);
            for i in -k..=k {
                for j in -k..=k {
                    let v = [vmax * i as f64 / k as f64, vmax * j as f64 / k as f64];
                    let c = coarse.cost(&v.to_vec()).unwrap_or(f64::INFINITY);
                    if c < best.0 {
                        best = (c, v);
                    }
                }
            }
            vec![best.1[0], best.1[1], 0.0, 0.0, 0.0, 0.0]
        }
    };
    // In pixels over the half window, so that every parameter has the same unit.
    let q: Vec<f64> = start.iter().map(|v| v * half_ms).collect();
    let smooth = SmoothContrast::new(win, (win.ev.len() / 20_000).max(1), 25.0, half_ms);
    let q = lbfgs(smooth, q, 100)?;
    Ok(q.iter().map(|v| v / half_ms).collect())
}
