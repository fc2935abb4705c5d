//! Board images straight from an event recording, without a neural network.
//!
//! 1. **Moments.** The event rate in 5 ms bins is high while the board moves and falls to the
//!    noise floor while it is held; every run of active bins is a candidate moment (slides and
//!    carries alike: the board detector decides which show a board).
//! 2. **Motion.** In a window centred on the moment's reference time, the board's image motion
//!    is an affine flow field `v(x) = v0 + A (x - c)` (pixels per millisecond) found by contrast
//!    maximisation: the variance of the image of warped events (each event moved to the
//!    reference time along the flow) is largest when the flow is right. With each vote spread
//!    by a quadratic B-spline the objective is continuously differentiable but not a sum of
//!    squares, so argmin's L-BFGS fits it with its exact gradient, from the best of a grid of
//!    translations.
//! 3. **Intensity.** The signed image of warped events is the brightness derivative along the
//!    motion, scaled by the displacement over the window (`-(d / C) dB/du`). Integrating it along
//!    the flow, from both sides with a leak, gives an intensity-like image of the board at the
//!    reference time. The window is symmetric about that time, so flow errors blur edges
//!    symmetrically instead of shifting them: no trail.

use anyhow::{Result, bail};
use rayon::prelude::*;
use serde::Serialize;

mod contrast;
mod moments;

use contrast::*;
pub use moments::*;

use crate::events::Event;
use crate::imageio::GrayImage;

/// How moments are found and images made.
#[derive(Debug, Clone, Serialize)]
pub struct EventFrameOptions {
    /// Activity bins, milliseconds.
    pub bin_ms: f64,
    /// Shortest moment, milliseconds.
    pub min_moment_ms: f64,
    /// Reconstruction window; by default chosen per moment so that the fastest part of the
    /// board moves `shift_px` over it.
    pub window_ms: Option<f64>,
    /// Board motion over an automatic window, pixels.
    pub shift_px: f64,
    /// Moments given by hand instead of found: microseconds from the recording's first event.
    pub slides: Option<Vec<(i64, i64)>>,
    /// Leak length of the integration along the flow, pixels.
    pub leak_px: f64,
    /// Refine the detected corners against the events ([`super::event_corners`]).
    pub refine_on_events: bool,
    /// Where the whole board is not found on a moment's image, use the largest part of it
    /// that shows ([`crate::target::part::detect_board_or_part`]): boards past the image's
    /// edge or the fisheye's circle.
    pub parts: bool,
    /// Each moment's view is where its motion ends, from images along it
    /// ([`super::event_rest`]): the floor board of the hand-eye chain.
    pub at_rest: bool,
    /// Calibrate from the carries between slides too ([`carries`]); by default found moments
    /// that move far faster than the rest are left out.
    pub keep_carries: bool,
}

impl Default for EventFrameOptions {
    fn default() -> Self {
        Self {
            bin_ms: 5.0,
            min_moment_ms: 60.0,
            window_ms: None,
            shift_px: 40.0,
            slides: None,
            leak_px: 30.0,
            refine_on_events: true,
            parts: true,
            at_rest: false,
            keep_carries: false,
        }
    }
}

/// Weight of each pixel's OFF events relative to its ON events, so that a pixel's ON and OFF
/// steps are equal in log intensity. Pixels' ON and OFF thresholds differ (mismatch of a few
/// per cent), which integration along the flow would add up into streaks; over a whole
/// session a pixel returns to its starting brightness, so `n_on C_on = n_off C_off` and
/// `C_off / C_on = n_on / n_off`. A prior of 20 events each keeps rarely firing pixels at 1.
pub fn polarity_balance(events: &[Event], sensor: (u32, u32)) -> Vec<f32> {
    let n = (sensor.0 * sensor.1) as usize;
    let mut on = vec![0u32; n];
    let mut off = vec![0u32; n];
    for e in events {
        if e.in_sensor(sensor) {
            let i = e.y as usize * sensor.0 as usize + e.x as usize;
            if e.on {
                on[i] += 1;
            } else {
                off[i] += 1;
            }
        }
    }
    on.iter()
        .zip(&off)
        .map(|(&a, &b)| (a as f32 + 20.0) / (b as f32 + 20.0))
        .collect()
}

/// Events as `(x, y, dt_ms, polarity)` relative to `t_ref`.
struct Windowed {
    ev: Vec<[f32; 4]>,
    centre: [f32; 2],
    /// Per event, `dt_ms` moved to the middle of its threshold step (see [`window`]).
    corrected: Vec<f32>,
}

/// A pixel's events more than this far apart belong to different edges (no time correction).
const SAME_EDGE_US: i64 = 30_000;

/// The events between `lo_us` and `hi_us`, with `rel_ms(t_us)` their time relative to the
/// image's reference time, milliseconds (of real time or of [`ProgressClock`] time).
fn window(
    events: &[Event],
    (lo_us, hi_us): (i64, i64),
    rel_ms: &dyn Fn(f64) -> f64,
    sensor: (u32, u32),
    balance: Option<&[f32]>,
) -> Windowed {
    let a = events.partition_point(|e| e.t_us < lo_us);
    let b = events.partition_point(|e| e.t_us <= hi_us);
    let w = sensor.0 as usize;
    // An event fires when the pixel's log intensity has moved a whole threshold; it stands
    // for the crossing of the middle of that step, half the interval since the pixel's last
    // event of the same polarity earlier (unless that was another edge). Without this, every
    // edge shows up about half a threshold late, i.e. behind the board.
    let mut last = vec![i64::MIN; 2 * w * sensor.1 as usize];
    let pre = events.partition_point(|e| e.t_us < lo_us.saturating_sub(SAME_EDGE_US));
    let slot = |e: &Event| 2 * (e.y as usize * w + e.x as usize) + e.on as usize;
    for e in &events[pre..a] {
        last[slot(e)] = e.t_us;
    }
    // Each event is placed at a deterministic random point of its pixel: at integer positions,
    // zero flow would stack every pixel's events on one grid point and win the contrast.
    let dither = |i: usize, k: u64| {
        let h = (i as u64 ^ k).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        ((h >> 40) as f32 / (1u64 << 24) as f32) - 0.5
    };
    // The first event of an edge has no earlier one: it takes half the interval to the next.
    let post = events.partition_point(|e| e.t_us <= hi_us.saturating_add(SAME_EDGE_US));
    let mut next_t = vec![i64::MAX; 2 * w * sensor.1 as usize];
    let mut next_of = vec![i64::MAX; b - a];
    for j in (a..post).rev() {
        let k = slot(&events[j]);
        if j < b {
            next_of[j - a] = next_t[k];
        }
        next_t[k] = events[j].t_us;
    }
    let mut corrected = Vec::with_capacity(b - a);
    let ev: Vec<[f32; 4]> = events[a..b]
        .iter()
        .enumerate()
        .map(|(i, e)| {
            let k = slot(e);
            let prev = last[k];
            last[k] = e.t_us;
            let next = next_of[i];
            let t = if prev != i64::MIN && e.t_us - prev <= SAME_EDGE_US {
                e.t_us as f64 - 0.5 * (e.t_us - prev) as f64
            } else if next != i64::MAX && next - e.t_us <= SAME_EDGE_US {
                e.t_us as f64 - 0.5 * (next - e.t_us) as f64
            } else {
                e.t_us as f64
            };
            corrected.push(rel_ms(t) as f32);
            [
                e.x as f32 + dither(i, 0x5151),
                e.y as f32 + dither(i, 0xA3A3_0000_0000),
                rel_ms(e.t_us as f64) as f32,
                match (e.on, balance) {
                    (true, _) => 1.0,
                    (false, None) => -1.0,
                    (false, Some(b)) => -b[e.y as usize * w + e.x as usize],
                },
            ]
        })
        .collect();
    let n = ev.len().max(1) as f32;
    let centre = [
        ev.iter().map(|e| e[0]).sum::<f32>() / n,
        ev.iter().map(|e| e[1]).sum::<f32>() / n,
    ];
    Windowed {
        ev,
        centre,
        corrected,
    }
}

/// Time measured in how far the board has moved: while a board slides, every pixel it
/// crosses fires events in proportion to the distance, so the count of events above the
/// background, scaled to the moment's duration, runs at a constant rate while the board
/// speeds up and slows down. A window that ends where the board stops needs it: in real time
/// the last part of the motion is slower and slower.
pub struct ProgressClock {
    t0_us: i64,
    bin_us: i64,
    /// Progress at each bin's start, milliseconds; one more entry than bins.
    at_bin_ms: Vec<f64>,
}

impl ProgressClock {
    /// The event count is taken in bins of real time this long, microseconds.
    const BIN_US: i64 = 1000;
    /// How long after a moment's end its clock still runs (the last events of the stop).
    const TAIL_US: i64 = 30_000;

    /// The clock of `moment` in a time-sorted stream; `None` without events above the
    /// background.
    pub fn new(events: &[Event], moment: (i64, i64)) -> Option<Self> {
        let bin_us = Self::BIN_US;
        let (t0, t1) = (moment.0, moment.1.saturating_add(Self::TAIL_US));
        let n_bins = usize::try_from((t1 - t0) / bin_us + 1).ok()?.min(1 << 24);
        let count = |lo: i64, hi: i64| {
            events.partition_point(|e| e.t_us < hi) - events.partition_point(|e| e.t_us < lo)
        };
        // The background: the quieter of the two stretches beside the moment (the board is
        // held before and after a slide), per bin.
        let quiet = [
            (t0.saturating_sub(150_000), t0.saturating_sub(50_000)),
            (t1.saturating_add(20_000), t1.saturating_add(120_000)),
        ]
        .iter()
        .filter(|(lo, hi)| {
            events.first().is_some_and(|e| e.t_us <= *lo)
                && events.last().is_some_and(|e| e.t_us >= *hi)
        })
        .map(|(lo, hi)| count(*lo, *hi) as f64 * bin_us as f64 / (hi - lo) as f64)
        .fold(f64::INFINITY, f64::min);
        let floor = if quiet.is_finite() { quiet } else { 0.0 };
        let mut at_bin_ms = Vec::with_capacity(n_bins + 1);
        let mut cum = 0.0;
        at_bin_ms.push(0.0);
        for k in 0..n_bins as i64 {
            let lo = t0 + k * bin_us;
            cum += (count(lo, lo + bin_us) as f64 - floor).max(0.0);
            at_bin_ms.push(cum);
        }
        if cum <= 0.0 {
            return None;
        }
        let scale = (moment.1 - moment.0).max(1) as f64 * 1e-3 / cum;
        at_bin_ms.iter_mut().for_each(|v| *v *= scale);
        Some(Self {
            t0_us: t0,
            bin_us,
            at_bin_ms,
        })
    }

    /// Progress at `t_us`, milliseconds (linear within a bin; constant outside the moment).
    pub fn ms(&self, t_us: f64) -> f64 {
        let f = (t_us - self.t0_us as f64) / self.bin_us as f64;
        let last = self.at_bin_ms.len() - 1;
        if f <= 0.0 {
            return 0.0;
        }
        if f >= last as f64 {
            return self.at_bin_ms[last];
        }
        let k = f as usize;
        let a = self.at_bin_ms[k];
        a + (self.at_bin_ms[k + 1] - a) * (f - k as f64)
    }

    /// The progress when the board has stopped.
    pub fn end_ms(&self) -> f64 {
        self.at_bin_ms[self.at_bin_ms.len() - 1]
    }

    /// The real time (microseconds) at which the progress reaches `ms`.
    pub fn time_at(&self, ms: f64) -> i64 {
        let k = self.at_bin_ms.partition_point(|v| *v < ms);
        if k == 0 {
            return self.t0_us;
        }
        let (a, b) = (
            self.at_bin_ms[k - 1],
            self.at_bin_ms.get(k).copied().unwrap_or(f64::MAX),
        );
        let f = if b > a { (ms - a) / (b - a) } else { 0.0 };
        self.t0_us + (((k - 1) as f64 + f) * self.bin_us as f64) as i64
    }
}

/// Integrate the signed warped-event image along the flow from both sides with a leak:
/// an intensity-like image (arbitrary offset and scale).
fn integrate_along_flow(
    g: &[f32],
    w: usize,
    h: usize,
    (p, c): (&[f64], [f32; 2]),
    half_ms: f64,
    leak_px: f64,
    support: &[bool],
) -> Vec<f32> {
    let sample = |x: f32, y: f32| -> Option<f32> {
        if x < 0.0 || y < 0.0 || x >= (w - 1) as f32 || y >= (h - 1) as f32 {
            return None;
        }
        let (x0, y0) = (x as usize, y as usize);
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let i = y0 * w + x0;
        Some(
            g[i] * (1.0 - fx) * (1.0 - fy)
                + g[i + 1] * fx * (1.0 - fy)
                + g[i + w] * (1.0 - fx) * fy
                + g[i + w + 1] * fx * fy,
        )
    };
    let k_max = (3.0 * leak_px) as usize;
    let decay = (-1.0 / leak_px as f32).exp();
    (0..w * h)
        .into_par_iter()
        .map(|i| {
            if !support[i] {
                return 0.0;
            }
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            let (vx, vy) = flow(p, c, x, y);
            let speed = vx.hypot(vy);
            if speed < 1e-6 {
                return 0.0;
            }
            let (ux, uy) = (vx / speed, vy / speed);
            // Displacement over the window at this pixel.
            let d = speed * 2.0 * half_ms as f32;
            // The pixel itself counts half to each side, so a step sits on its edge and not
            // half a pixel behind it.
            let (mut back, mut fwd, mut wt) = (0f32, 0f32, decay);
            for k in 1..k_max {
                let kf = k as f32;
                if let Some(v) = sample(x - kf * ux, y - kf * uy) {
                    back += wt * v;
                }
                if let Some(v) = sample(x + kf * ux, y + kf * uy) {
                    fwd += wt * v;
                }
                wt *= decay;
            }
            // B(x) - B(far behind) = -(C/d) sum behind; B(x) - B(far ahead) = (C/d) sum ahead.
            0.5 * (fwd - back) / d
        })
        .collect()
}

/// The half window around `t_ref` that holds a quarter of the moment's events, at most 30 k:
/// enough for the first flow estimate whatever the speed.
fn initial_half_window_ms(events: &[Event], t_ref: i64, moment: (i64, i64)) -> f64 {
    let a = events.partition_point(|e| e.t_us < moment.0);
    let b = events.partition_point(|e| e.t_us <= moment.1);
    if b <= a {
        return 1.0;
    }
    let want = ((b - a) / 4).clamp(500, 30_000);
    let mid = events.partition_point(|e| e.t_us < t_ref);
    let lo = mid.saturating_sub(want / 2).max(a);
    let hi = (mid + want / 2).min(b.saturating_sub(1)).max(lo);
    let half_us = (t_ref - events[lo].t_us)
        .max(events[hi].t_us - t_ref)
        .max(250);
    half_us as f64 * 1e-3
}

/// Pixels where warped events gather well above the background rate (board edges), with a
/// 2 px margin: noise events elsewhere would add streaks along the integration.
fn event_support(win: &Windowed, p: &[f64], w: usize, h: usize) -> Vec<bool> {
    let count = warped_image(win, p, w, h, false, 1);
    let boxed = box_sum(&count, w, h, 1);
    let mut sorted: Vec<f32> = boxed.iter().step_by(7).copied().collect();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let nu = sorted[sorted.len() / 2].max(0.0);
    let busy = sorted[sorted.len() * 995 / 1000];
    // Above the background (Poisson) and a fair part of the busiest edges' density.
    let thr = (nu + 4.0 * nu.sqrt() + 2.0).max(0.15 * busy);
    let dense: Vec<bool> = boxed.iter().map(|v| *v > thr).collect();
    dilate(&dense, w, h, 2)
}

/// Sum over the `(2r+1)^2` box around each pixel (clipped at the border).
fn box_sum(v: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut rows = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            rows[y * w + x] = v[y * w + a..=y * w + b].iter().sum();
        }
    }
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        for x in 0..w {
            out[y * w + x] = (a..=b).map(|yy| rows[yy * w + x]).sum();
        }
    }
    out
}

/// Set every pixel within `r` (a square) of a set pixel.
fn dilate(m: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    let f: Vec<f32> = m.iter().map(|&b| b as u8 as f32).collect();
    box_sum(&f, w, h, r).into_iter().map(|v| v > 0.0).collect()
}

/// The time base of an image: real time, or progress ([`ProgressClock`]).
#[derive(Clone, Copy)]
pub enum Timebase<'a> {
    /// The image at the middle of the moment, in real time.
    Real,
    /// The image where the board has made fraction `at` of its progress, from a window that
    /// stays inside the moment.
    /// At fraction `at` of the progress `clock` measures.
    Progress {
        /// The board's progress over time.
        clock: &'a ProgressClock,
        /// The fraction, 0 to 1.
        at: f64,
    },
}

/// A time base placed on one moment: the reference time, and the longest half window that
/// stays inside the moment.
struct Resolved<'a> {
    base: Timebase<'a>,
    t_ref: i64,
    /// The reference on the progress clock, milliseconds.
    ref_progress_ms: f64,
    max_half_ms: f64,
    moment: (i64, i64),
}

impl<'a> Resolved<'a> {
    fn new(base: Timebase<'a>, moment: (i64, i64)) -> Self {
        match base {
            Timebase::Real => Self {
                base,
                t_ref: moment.0 + (moment.1 - moment.0) / 2,
                ref_progress_ms: 0.0,
                max_half_ms: 0.5 * ((moment.1 - moment.0) as f64 * 1e-3).max(2.0),
                moment,
            },
            Timebase::Progress { clock, at } => {
                let at = at.clamp(0.0, 1.0);
                let r = at * clock.end_ms();
                Self {
                    base,
                    t_ref: clock.time_at(r),
                    ref_progress_ms: r,
                    max_half_ms: (at.min(1.0 - at) * clock.end_ms()).max(1.0),
                    moment,
                }
            }
        }
    }

    /// A time relative to the reference, milliseconds (of real time or of progress).
    fn rel_ms(&self, t_us: f64) -> f64 {
        match self.base {
            Timebase::Real => (t_us - self.t_ref as f64) * 1e-3,
            Timebase::Progress { clock, .. } => clock.ms(t_us) - self.ref_progress_ms,
        }
    }

    /// The window of half length `half_ms` about the reference, microseconds.
    fn bounds(&self, half_ms: f64) -> (i64, i64) {
        match self.base {
            Timebase::Real => {
                let half_us = (half_ms * 1000.0) as i64;
                (self.t_ref - half_us, self.t_ref + half_us)
            }
            Timebase::Progress { clock, .. } => (
                clock.time_at(self.ref_progress_ms - half_ms),
                clock.time_at(self.ref_progress_ms + half_ms),
            ),
        }
    }
}

/// The image of the moment `(t_start, t_end)` at its middle, with what was measured.
pub fn reconstruct(
    events: &[Event],
    sensor: (u32, u32),
    moment: (i64, i64),
    opts: &EventFrameOptions,
    balance: Option<&[f32]>,
) -> Result<Option<Frame>> {
    reconstruct_at(events, sensor, moment, Timebase::Real, opts, balance)
}

/// The first flow fit of a moment's image at its middle ([`first_flow`]): enough to tell a
/// carry from a slide ([`carries`]) before the rest of the image is made
/// ([`reconstruct_from`]).
#[derive(Debug, Clone)]
pub struct FirstFlow {
    /// Half the fitted window, milliseconds.
    pub half_ms: f64,
    flow: Vec<f64>,
    /// The fastest board pixel's speed on the image, pixels per millisecond.
    pub speed_px_per_ms: f64,
    /// Events in the fitted window.
    pub events: usize,
}

impl FirstFlow {
    /// What was measured of the moment `(t_start, t_end)` this fit belongs to, for a moment
    /// whose image is not made (a carry).
    pub fn moment(&self, (t_start_us, t_end_us): (i64, i64)) -> Moment {
        let p = |i: usize| self.flow.get(i).copied().unwrap_or(0.0);
        Moment {
            t_start_us,
            t_end_us,
            t_ref_us: t_start_us + (t_end_us - t_start_us) / 2,
            window_ms: 2.0 * self.half_ms,
            events: self.events,
            flow_px_per_ms: [p(0), p(1)],
            flow_affine: [p(2), p(3), p(4), p(5)],
            shift_px: self.speed_px_per_ms * 2.0 * self.half_ms,
        }
    }
}

/// The largest displacement of `win`'s events (a sample of them) over a window of
/// `2 half_ms` under the flow `p`, pixels.
fn largest_shift(win: &Windowed, p: &[f64], half_ms: f64) -> f64 {
    win.ev
        .iter()
        .step_by((win.ev.len() / 2000).max(1))
        .map(|e| {
            let (vx, vy) = flow(p, win.centre, e[0], e[1]);
            (vx.hypot(vy) as f64) * 2.0 * half_ms
        })
        .fold(0.0, f64::max)
}

/// The first flow fit of the moment `(t_start, t_end)` at its middle; `None` where the window
/// holds too few events for an image.
pub fn first_flow(
    events: &[Event],
    sensor: (u32, u32),
    moment: (i64, i64),
    opts: &EventFrameOptions,
    balance: Option<&[f32]>,
) -> Result<Option<FirstFlow>> {
    let r = Resolved::new(Timebase::Real, moment);
    Ok(
        fit_first(events, sensor, &r, Timebase::Real, opts, balance)?.map(
            |(half_ms, win, flow)| FirstFlow {
                half_ms,
                speed_px_per_ms: largest_shift(&win, &flow, half_ms) / (2.0 * half_ms),
                events: win.ev.len(),
                flow,
            },
        ),
    )
}

/// [`reconstruct`], going on from the moment's [`first_flow`].
pub fn reconstruct_from(
    events: &[Event],
    sensor: (u32, u32),
    moment: (i64, i64),
    opts: &EventFrameOptions,
    balance: Option<&[f32]>,
    first: FirstFlow,
) -> Result<Option<Frame>> {
    reconstruct_with(
        events,
        sensor,
        moment,
        Timebase::Real,
        opts,
        balance,
        Some(first),
    )
}

/// The image of a moment at the time `base` says, with what was measured. The window is
/// symmetric about that time, so flow errors blur edges without shifting them.
pub fn reconstruct_at(
    events: &[Event],
    sensor: (u32, u32),
    moment: (i64, i64),
    base: Timebase<'_>,
    opts: &EventFrameOptions,
    balance: Option<&[f32]>,
) -> Result<Option<Frame>> {
    reconstruct_with(events, sensor, moment, base, opts, balance, None)
}

/// The first window of a moment and its flow: `(half window ms, window, flow)`.
fn fit_first(
    events: &[Event],
    sensor: (u32, u32),
    r: &Resolved<'_>,
    base: Timebase<'_>,
    opts: &EventFrameOptions,
    balance: Option<&[f32]>,
) -> Result<Option<(f64, Windowed, Vec<f64>)>> {
    let (w, h) = (sensor.0 as usize, sensor.1 as usize);
    if w < 8 || h < 8 {
        bail!("sensor {}x{} is too small", w, h);
    }
    let half_ms = match (opts.window_ms, base) {
        (Some(m), Timebase::Real) => m / 2.0,
        (Some(m), Timebase::Progress { .. }) => (m / 2.0).min(r.max_half_ms),
        (None, Timebase::Real) => initial_half_window_ms(events, r.t_ref, r.moment),
        (None, Timebase::Progress { .. }) => 0.5 * r.max_half_ms,
    };
    let win = window(events, r.bounds(half_ms), &|t| r.rel_ms(t), sensor, balance);
    if win.ev.len() < 500 {
        return Ok(None);
    }
    let p = estimate_flow(&dense_events(&win, w, h), half_ms, None)?;
    Ok(Some((half_ms, win, p)))
}

fn reconstruct_with(
    events: &[Event],
    sensor: (u32, u32),
    moment: (i64, i64),
    base: Timebase<'_>,
    opts: &EventFrameOptions,
    balance: Option<&[f32]>,
    first: Option<FirstFlow>,
) -> Result<Option<Frame>> {
    let (w, h) = (sensor.0 as usize, sensor.1 as usize);
    let r = Resolved::new(base, moment);
    let (t_ref, max_half_ms) = (r.t_ref, r.max_half_ms);
    let rel_ms = |t: f64| r.rel_ms(t);
    let bounds = |half_ms: f64| r.bounds(half_ms);
    let fitted = match first {
        Some(f) => {
            let win = window(events, bounds(f.half_ms), &rel_ms, sensor, balance);
            (win.ev.len() >= 500).then_some((f.half_ms, win, f.flow))
        }
        None => fit_first(events, sensor, &r, base, opts, balance)?,
    };
    let Some((mut half_ms, mut win, mut p)) = fitted else {
        return Ok(None);
    };
    if opts.window_ms.is_none() {
        // Rescale the window so the fastest part moves `shift_px`, and fit again.
        for _ in 0..2 {
            let s = largest_shift(&win, &p, half_ms).max(1e-3);
            let next = (half_ms * opts.shift_px / s).clamp(0.5, max_half_ms);
            if (next / half_ms - 1.0).abs() < 0.15 {
                break;
            }
            half_ms = next;
            win = window(events, bounds(half_ms), &rel_ms, sensor, balance);
            if win.ev.len() < 500 {
                return Ok(None);
            }
            p = estimate_flow(&dense_events(&win, w, h), half_ms, Some(&p))?;
        }
    }
    let mut g = warped_image(&win, &p, w, h, true, 1);
    let dense = event_support(&win, &p, w, h);
    for (v, s) in g.iter_mut().zip(&dense) {
        if !*s {
            *v = 0.0;
        }
    }
    let support = dilate(&dense, w, h, 10);
    let b = integrate_along_flow(&g, w, h, (&p, win.centre), half_ms, opts.leak_px, &support);
    // The events' image for the corner fit, at the middle of each threshold step: the image
    // above is for finding the board, this one for placing its corners.
    let timed = Windowed {
        ev: win
            .ev
            .iter()
            .zip(&win.corrected)
            .map(|(e, t)| [e[0], e[1], *t, e[3]])
            .collect(),
        centre: win.centre,
        corrected: Vec::new(),
    };
    let mut edges = warped_image(&timed, &p, w, h, true, 1);
    for (v, s) in edges.iter_mut().zip(&dense) {
        if !*s {
            *v = 0.0;
        }
    }
    // To 8 bits by robust percentiles of the supported pixels; grey outside.
    let mut vals: Vec<f32> = b
        .iter()
        .zip(&support)
        .filter(|(_, s)| **s)
        .map(|(v, _)| *v)
        .collect();
    vals.sort_by(|a, b| a.total_cmp(b));
    if vals.is_empty() {
        // No pixel gathered events above the background: nothing to show.
        return Ok(None);
    }
    let lo = vals[vals.len() / 100];
    let hi = vals[vals.len() * 99 / 100];
    let scale = if hi > lo { 1.0 / (hi - lo) } else { 1.0 };
    let mid = 0.5 * (lo + hi);
    let data: Vec<u8> = b
        .iter()
        .zip(&support)
        .map(|(v, s)| {
            let u = if *s {
                (v - lo) * scale
            } else {
                (mid - lo) * scale
            };
            (u.clamp(0.0, 1.0) * 255.0).round() as u8
        })
        .collect();
    let shift_px = largest_shift(&win, &p, half_ms);
    let (mut bx0, mut by0, mut bx1, mut by1) = (w, h, 0, 0);
    for (i, _) in support.iter().enumerate().filter(|(_, s)| **s) {
        let (x, y) = (i % w, i / w);
        bx0 = bx0.min(x);
        by0 = by0.min(y);
        bx1 = bx1.max(x);
        by1 = by1.max(y);
    }
    Ok(Some(Frame {
        image: GrayImage {
            width: sensor.0,
            height: sensor.1,
            data,
        },
        board_box: [
            bx0 as u32,
            by0 as u32,
            bx1.max(bx0) as u32,
            by1.max(by0) as u32,
        ],
        edges,
        flow: p.clone(),
        centre: win.centre,
        moment: Moment {
            t_start_us: moment.0,
            t_end_us: moment.1,
            t_ref_us: t_ref,
            window_ms: 2.0 * half_ms,
            events: win.ev.len(),
            flow_px_per_ms: [p[0], p[1]],
            flow_affine: [p[2], p[3], p[4], p[5]],
            shift_px,
        },
    }))
}

/// The image of one moment, with what made it.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The intensity-like image the board is detected on.
    pub image: GrayImage,
    /// Where it holds anything (events gathered): `[x0, y0, x1, y1]`, inclusive; uniform grey
    /// elsewhere.
    pub board_box: [u32; 4],
    /// The signed image of warped events (the brightness derivative along the motion, scaled
    /// by the displacement), row-major over the sensor; zero away from the board's edges.
    pub edges: Vec<f32>,
    flow: Vec<f64>,
    centre: [f32; 2],
    /// The moment this image was made from.
    pub moment: Moment,
}

impl Frame {
    /// The image cut to [`Frame::board_box`] with a margin, and the cut's origin: detectors
    /// spend their time in proportion to the area.
    pub fn board_image(&self, margin: u32) -> (GrayImage, [u32; 2]) {
        let [x0, y0, x1, y1] = self.board_box;
        let (w, h) = (self.image.width, self.image.height);
        let (x0, y0) = (x0.saturating_sub(margin), y0.saturating_sub(margin));
        let (x1, y1) = ((x1 + margin).min(w - 1), (y1 + margin).min(h - 1));
        (self.image.crop(x0, y0, x1 + 1 - x0, y1 + 1 - y0), [x0, y0])
    }

    /// Unit direction of the board's image motion at a pixel.
    pub fn motion_direction(&self, x: f64, y: f64) -> [f64; 2] {
        let (vx, vy) = flow(&self.flow, self.centre, x as f32, y as f32);
        let n = vx.hypot(vy).max(1e-12);
        [(vx / n) as f64, (vy / n) as f64]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use argmin::core::{CostFunction, Gradient};
    use rand::{Rng, SeedableRng};

    fn noise(rng: &mut impl Rng, t0: i64, t1: i64, n: usize) -> Vec<Event> {
        (0..n)
            .map(|_| Event {
                t_us: rng.random_range(t0..t1),
                x: rng.random_range(0..640),
                y: rng.random_range(0..480),
                on: rng.random_bool(0.5),
            })
            .collect()
    }

    #[test]
    fn carries_are_the_moments_far_faster_than_the_slides() {
        // Speed (px/ms) and event rate (events/ms) of a session of the independent simulator
        // (tools/esim_board.py): slides, carries, a moment without an image. One carry's flow
        // fit failed ([0.066, 3489]: a slide's speed): the product puts it with the slides,
        // its rate with the carries.
        let slides = [
            [0.026, 167.0],
            [0.068, 317.0],
            [0.047, 245.0],
            [0.051, 133.0],
            [0.055, 241.0],
            [0.028, 231.0],
            [0.046, 254.0],
            [0.076, 375.0],
        ];
        let fast = [
            [2.539, 3594.0],
            [12.0, 10042.0],
            [4.23, 2249.0],
            [0.999, 3553.0],
            [0.066, 3489.0],
        ];
        let score: Vec<Option<[f64; 2]>> = slides
            .iter()
            .chain(&fast)
            .map(|&s| Some(s))
            .chain([None])
            .collect();
        let c = carries(&score);
        assert_eq!(c, [[false; 8].as_slice(), &[true; 5], &[false]].concat());
        // One kind of moment only, spread over forty times in product and 10 in rate, with
        // gaps of 3.3: the groups' means are not far enough apart, so nothing is a carry.
        let even: Vec<Option<[f64; 2]>> = [
            [0.02, 150.0],
            [0.03, 130.0],
            [0.04, 125.0],
            [0.05, 140.0],
            [0.06, 150.0],
            [0.09, 330.0],
            [0.1, 400.0],
            [0.12, 500.0],
            [0.15, 800.0],
        ]
        .iter()
        .map(|&s| Some(s))
        .collect();
        assert!(carries(&even).iter().all(|c| !c));
        // Fewer than three slower moments: no split.
        let two = [
            Some([0.02, 100.0]),
            Some([0.03, 100.0]),
            Some([2.0, 1000.0]),
            Some([3.0, 1000.0]),
            Some([4.0, 1000.0]),
        ];
        assert!(carries(&two).iter().all(|c| !c));
    }

    #[test]
    fn moments_are_the_bursts_even_with_a_corrupt_far_timestamp() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut ev = noise(&mut rng, 0, 3_000_000, 90_000);
        ev.extend(noise(&mut rng, 1_000_000, 1_300_000, 300_000));
        ev.extend(noise(&mut rng, 2_000_000, 2_200_000, 200_000));
        ev.sort_by_key(|e| e.t_us);
        let opts = EventFrameOptions::default();
        let m = find_moments(&ev, &opts);
        assert_eq!(m.len(), 2, "{m:?}");
        // Within a bin and the averaging's half width of each burst's start and end.
        for ((a, b), (ta, tb)) in m
            .iter()
            .zip([(1_000_000, 1_300_000), (2_000_000, 2_200_000)])
        {
            assert!(
                (a - ta).abs() <= 30_000 && (b - tb).abs() <= 30_000,
                "{a}..{b}"
            );
        }
        // One event 2^52 us later: bins are sparse, nothing is allocated for the gap.
        ev.push(Event {
            t_us: 1 << 52,
            x: 0,
            y: 0,
            on: true,
        });
        assert_eq!(find_moments(&ev, &opts), m);
    }

    /// The spline-vote contrast's gradient is the derivative of its cost, for every affine
    /// parameter.
    #[test]
    fn smooth_contrast_gradient_matches_finite_differences() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let ev: Vec<[f32; 4]> = (0..3000)
            .map(|_| {
                [
                    rng.random_range(50.0..150.0f32),
                    rng.random_range(40.0..120.0f32),
                    rng.random_range(-10.0..10.0f32),
                    1.0,
                ]
            })
            .collect();
        let win = Windowed {
            ev,
            centre: [100.0, 80.0],
            corrected: Vec::new(),
        };
        let problem = SmoothContrast::new(&win, 1, 25.0, 10.0);
        for q in [
            vec![0.3, -0.2, 0.05, 0.1, -0.07, 0.02],
            vec![2.1, 1.7, -0.4, 0.3, 0.2, -0.5],
        ] {
            let g = problem.gradient(&q).unwrap();
            for i in 0..6 {
                let h = 1e-3;
                let (mut a, mut b) = (q.clone(), q.clone());
                a[i] += h;
                b[i] -= h;
                let fd = (problem.cost(&a).unwrap() - problem.cost(&b).unwrap()) / (2.0 * h);
                assert!(
                    (fd - g[i]).abs() <= 0.05 * g[i].abs() + 2e-5,
                    "parameter {i}: gradient {} against finite difference {fd}",
                    g[i]
                );
            }
        }
    }

    /// Dots moving at a known velocity fire events along their path: contrast maximisation
    /// recovers the velocity.
    #[test]
    fn contrast_maximisation_recovers_a_known_flow() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let v = [0.31f64, -0.17]; // px per ms
        let dots: Vec<[f64; 2]> = (0..400)
            .map(|_| {
                [
                    rng.random_range(100.0..500.0),
                    rng.random_range(100.0..380.0),
                ]
            })
            .collect();
        let t_ref = 10_000_000i64;
        let mut ev = Vec::new();
        for k in -40..=40i64 {
            let t_ms = k as f64 * 0.5;
            for d in &dots {
                ev.push(Event {
                    t_us: t_ref + (t_ms * 1000.0) as i64,
                    x: (d[0] + v[0] * t_ms).round() as i16,
                    y: (d[1] + v[1] * t_ms).round() as i16,
                    on: true,
                });
            }
        }
        ev.sort_by_key(|e| e.t_us);
        let rel = |t: f64| (t - t_ref as f64) * 1e-3;
        let win = window(
            &ev,
            (t_ref - 20_000, t_ref + 20_000),
            &rel,
            (640, 480),
            None,
        );
        let p = estimate_flow(&win, 20.0, None).unwrap();
        assert!(
            (p[0] - v[0]).abs() < 0.01 && (p[1] - v[1]).abs() < 0.01,
            "flow {:?} against {v:?}",
            &p[..2]
        );
        let a = p[2..].iter().map(|x| x.abs()).fold(0.0, f64::max);
        assert!(a < 0.01, "a uniform flow has no affine part: {:?}", &p[2..]);
    }
}
