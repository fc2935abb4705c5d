//! Where a slide ends: the board's corners at rest, for the hand-eye chain, which needs the
//! floor board's pose after the slide (the RGB images see it there).
//!
//! No event fires once the board has stopped, and an image warped to the end of the motion
//! extrapolates the flow over the whole window: its errors then shift the edges instead of
//! blurring them (and a window that ends at the stop lets the affine part shrink the events
//! towards a point, raising the contrast without being the motion). So the corners are found
//! on images at 1/6, 1/2 and 5/6 of the slide's progress ([`ProgressClock`]: time measured in
//! events above the background, which grow with the distance moved, so the board moves at a
//! constant rate in it), each from a window symmetric about its time; each corner's path is
//! fitted as a straight line in progress and read where the progress ends.

use anyhow::Result;
use nalgebra::{Point2, Vector2};

use super::event_corners::detect_on_frame;
use super::event_frames::{EventFrameOptions, Frame, ProgressClock, Timebase, reconstruct_at};
use crate::events::Event;
use crate::target::Target;
use crate::target::detect::Detection;

/// Where along the slide's progress the images are made.
pub const REST_FRACTIONS: [f64; 3] = [1.0 / 6.0, 0.5, 5.0 / 6.0];

/// The images along one slide and their progress fractions.
pub struct SlideFrames {
    /// `(progress fraction, image)` pairs, at [`REST_FRACTIONS`].
    pub frames: Vec<(f64, Frame)>,
    /// Real time where the board comes to rest (99.5 % of the progress), microseconds.
    pub t_rest_us: i64,
}

/// Images of `moment` at [`REST_FRACTIONS`] of its progress; `None` without enough events.
pub fn slide_frames(
    events: &[Event],
    sensor: (u32, u32),
    moment: (i64, i64),
    opts: &EventFrameOptions,
    balance: Option<&[f32]>,
) -> Result<Option<SlideFrames>> {
    let Some(clock) = ProgressClock::new(events, moment) else {
        return Ok(None);
    };
    let mut frames = Vec::new();
    for at in REST_FRACTIONS {
        let base = Timebase::Progress { clock: &clock, at };
        if let Some(f) = reconstruct_at(events, sensor, moment, base, opts, balance)? {
            frames.push((at, f));
        }
    }
    Ok(Some(SlideFrames {
        frames,
        t_rest_us: clock.time_at(0.995 * clock.end_ms()),
    }))
}

/// The board's corners at rest: detected on each image of the slide, each corner's path a
/// least-squares line in progress, read at its end. At least two images must show the board.
/// Also returns the lines' RMS residual, pixels (0 with two images).
pub fn rest_corners(
    frames: &[(f64, Frame)],
    target: &Target,
    refine: bool,
) -> Result<Option<(Detection, f64)>> {
    let mut seen: Vec<(f64, Detection)> = Vec::new();
    for (at, f) in frames {
        if let Some(mut d) = detect_on_frame(f, target, false, refine)? {
            // A board that a half turn maps onto itself may be labelled either way round:
            // follow the first image's labels.
            if let Some((_, first)) = seen.first() {
                let n = d.corners.len();
                let cost = |rev: bool| -> f64 {
                    (0..n)
                        .map(|i| {
                            (d.corners[if rev { n - 1 - i } else { i }] - first.corners[i]).norm()
                        })
                        .sum()
                };
                if cost(true) < cost(false) {
                    d.corners.reverse();
                }
            }
            seen.push((*at, d));
        }
    }
    if seen.len() < 2 {
        return Ok(None);
    }
    let k = seen.len() as f64;
    let mean_at = seen.iter().map(|s| s.0).sum::<f64>() / k;
    let var_at: f64 = seen.iter().map(|s| (s.0 - mean_at).powi(2)).sum();
    let n = seen[0].1.corners.len();
    let mut rest = Vec::with_capacity(n);
    let mut ss = 0.0;
    for i in 0..n {
        let mean = seen
            .iter()
            .map(|s| s.1.corners[i].coords)
            .sum::<Vector2<f64>>()
            / k;
        let slope = seen
            .iter()
            .map(|s| (s.1.corners[i].coords - mean) * (s.0 - mean_at))
            .sum::<Vector2<f64>>()
            / var_at;
        for s in &seen {
            ss += (mean + slope * (s.0 - mean_at) - s.1.corners[i].coords).norm_squared();
        }
        rest.push(Point2::from(mean + slope * (1.0 - mean_at)));
    }
    let dof = ((seen.len() - 2) * n).max(1) as f64;
    let last = &seen.last().expect("two or more").1;
    Ok(Some((
        Detection {
            corners: rest,
            detector: last.detector,
            grid: last.grid,
        },
        if seen.len() > 2 {
            (ss / dof).sqrt()
        } else {
            0.0
        },
    )))
}
