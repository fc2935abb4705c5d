//! Step 1: the calibration moments, runs of active 5 ms bins, and which of them are carries.

use serde::Serialize;

use super::*;

/// One moment of the recording and the image made of it.
#[derive(Debug, Clone, Serialize)]
pub struct Moment {
    /// Where the activity starts and ends, microseconds.
    pub t_start_us: i64,
    /// Where the activity ends, microseconds.
    pub t_end_us: i64,
    /// The time the image (or the view, at rest) shows.
    pub t_ref_us: i64,
    /// The reconstruction window, milliseconds, and the events in it.
    pub window_ms: f64,
    /// Events in the reconstruction window.
    pub events: usize,
    /// Flow at the events' centroid, pixels per millisecond, and its affine part.
    pub flow_px_per_ms: [f64; 2],
    /// The affine part of the flow, per millisecond (`[dudx, dudy, dvdx, dvdy]`).
    pub flow_affine: [f64; 4],
    /// Largest motion over the window among the events, pixels.
    pub shift_px: f64,
}

/// Runs of activity: `(t_start_us, t_end_us)` of every moment in a time-sorted stream.
pub fn find_moments(events: &[Event], opts: &EventFrameOptions) -> Vec<(i64, i64)> {
    let Some(first) = events.first() else {
        return Vec::new();
    };
    let bin_us = (opts.bin_ms * 1000.0).max(100.0) as i64;
    // Non-empty bins only, `(index, count)` (the events are time-sorted): a pause of hours, or a
    // corrupt timestamp far from the others, costs nothing.
    let mut bins: Vec<(i64, u32)> = Vec::new();
    for e in events {
        let k = (e.t_us - first.t_us) / bin_us;
        match bins.last_mut() {
            Some((j, c)) if *j == k => *c += 1,
            _ => bins.push((k, 1)),
        }
    }
    // Empty bins count towards the floor, except within a pause of over a second (a paused
    // recording, a corrupt timestamp): those say nothing about the sensor's noise.
    let pause = (1_000_000 / bin_us).max(1);
    let empty: i64 = bins
        .windows(2)
        .map(|w| w[1].0 - w[0].0 - 1)
        .filter(|gap| *gap <= pause)
        .sum();
    let total = empty + bins.len() as i64;
    let mut sorted: Vec<u32> = bins.iter().map(|(_, c)| *c).collect();
    sorted.sort_unstable();
    // Quantile over every bin, the empty ones being the smallest.
    let q = |f: f64| {
        let i = ((total - 1) as f64 * f) as i64;
        if i < empty {
            0.0
        } else {
            sorted[(i - empty) as usize] as f64
        }
    };
    // The noise floor: the rate while the board is held (at least a tenth of the time).
    let floor = q(0.1);
    // Each bin's count averaged over the 11 bins around it: a slow slide of a far board under
    // a noisy sensor adds only 15-40 % to the noise's rate (the independent simulator's
    // coarse sensor, docs/intrinsics.md), within a single bin's Poisson spread but well
    // outside that of the average.
    const HALF: i64 = 5;
    let boxed = box_mean_sparse(&bins, HALF);
    // Active: clearly above the floor (the average's 8 sigma for a Poisson count, 10 % of the
    // floor, and at least 20 events a bin).
    let n = (2 * HALF + 1) as f64;
    let thr = floor + (8.0 * (floor / n).sqrt()).max(0.1 * floor).max(20.0);
    let min_bins = (opts.min_moment_ms / opts.bin_ms).ceil() as i64;
    // Runs of active bins, bridging gaps of up to two quiet (or empty) bins.
    let mut runs: Vec<(i64, i64)> = Vec::new();
    for (b, _) in bins.iter().zip(&boxed).filter(|(_, m)| **m > thr) {
        match runs.last_mut() {
            Some((_, end)) if b.0 - *end <= 3 => *end = b.0,
            _ => runs.push((b.0, b.0)),
        }
    }
    // The average runs up to half its width (25 ms) past a sharp start or stop; trimming the
    // runs to their outermost active bins was tried and cut slow slides' ends, which made
    // their images worse (docs/intrinsics.md).
    runs.iter()
        .filter(|(start, end)| end + 1 - start >= min_bins)
        .map(|&(start, end)| (first.t_us + start * bin_us, first.t_us + (end + 1) * bin_us))
        .collect()
}

/// Per non-empty bin `(index, count)` (indices increasing), the mean count over the bins
/// `index - half ..= index + half`, the missing ones counting zero.
pub(crate) fn box_mean_sparse(bins: &[(i64, u32)], half: i64) -> Vec<f64> {
    let (mut lo, mut hi, mut sum) = (0usize, 0usize, 0u64);
    bins.iter()
        .map(|&(k, _)| {
            while hi < bins.len() && bins[hi].0 <= k + half {
                sum += u64::from(bins[hi].1);
                hi += 1;
            }
            while bins[lo].0 < k - half {
                sum -= u64::from(bins[lo].1);
                lo += 1;
            }
            sum as f64 / (2 * half + 1) as f64
        })
        .collect()
}

/// How far apart slides and carries are, at least, in the product of a moment's board speed
/// and event rate ([`motion_score`]): the geometric means of the two groups differ by this
/// factor. Both factors grow with the board's image speed (the event rate is the speed times
/// the edges' length), so the product separates the kinds where both are measured well; in
/// the sessions measured (docs/intrinsics.md) slides score 3-140 and carries 460-120,000.
pub const CARRY_SCORE_RATIO: f64 = 25.0;

/// The same for the event rate alone, which needs no flow fit: a carry whose fit failed (its
/// speed measured as a slide's) still has a carry's rate, 3-20 times a slide's.
pub const CARRY_RATE_RATIO: f64 = 5.0;

/// The smallest gap, as a ratio of neighbouring sorted values, where slides and carries split.
pub const CARRY_GAP_RATIO: f64 = 3.0;

/// A moment's board speed on its image (px/ms) and its event rate (events/ms), from its first
/// flow fit.
pub fn motion_score(f: &FirstFlow) -> [f64; 2] {
    [
        f.speed_px_per_ms,
        f.events as f64 / (2.0 * f.half_ms).max(1e-3),
    ]
}

/// Which moments are carries, from each moment's speed and event rate ([`motion_score`];
/// `None` where no image was made): those in the fast group of the product of the two, or of
/// the rate alone ([`fast_group`]). Otherwise none is: every moment is then of one kind. A
/// slide wrongly called a carry costs one view; a carry kept as a slide biases the model:
/// carries are fast and turn the board, so their images fit the flow's affine model less
/// well than a slide's (docs/intrinsics.md).
pub fn carries(score: &[Option<[f64; 2]>]) -> Vec<bool> {
    let product: Vec<Option<f64>> = score.iter().map(|s| s.map(|[v, r]| v * r)).collect();
    let rate: Vec<Option<f64>> = score.iter().map(|s| s.map(|[_, r]| r)).collect();
    fast_group(&product, CARRY_SCORE_RATIO)
        .into_iter()
        .zip(fast_group(&rate, CARRY_RATE_RATIO))
        .map(|(a, b)| a || b)
        .collect()
}

/// The values above a split of their logarithms in two groups as Otsu's threshold does (the
/// split with the largest variance between the groups, at least three values below), where
/// the values on either side of the split are [`CARRY_GAP_RATIO`] apart and the groups'
/// geometric means `group_ratio`; else none.
pub(crate) fn fast_group(values: &[Option<f64>], group_ratio: f64) -> Vec<bool> {
    let mut v: Vec<f64> = values
        .iter()
        .flatten()
        .copied()
        .filter(|s| s.is_finite() && *s > 0.0)
        .collect();
    v.sort_by(f64::total_cmp);
    let ln: Vec<f64> = v.iter().map(|s| s.ln()).collect();
    let mean_ln = |a: &[f64]| a.iter().sum::<f64>() / a.len() as f64;
    let between = |k: usize| {
        let d = mean_ln(&ln[k..]) - mean_ln(&ln[..k]);
        (k * (v.len() - k)) as f64 * d * d
    };
    let split = (3..v.len()).max_by(|&a, &b| between(a).total_cmp(&between(b)));
    match split {
        Some(k)
            if v[k] / v[k - 1] >= CARRY_GAP_RATIO
                && mean_ln(&ln[k..]) - mean_ln(&ln[..k]) >= group_ratio.ln() =>
        {
            let limit = v[k - 1];
            values
                .iter()
                .map(|s| s.is_some_and(|s| s > limit))
                .collect()
        }
        _ => vec![false; values.len()],
    }
}
