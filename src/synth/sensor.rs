//! The event sensor of hmdkit's simulators, ESIM-style, shared by the calibration sessions
//! ([`super::raw`]) and the egocentric sequences ([`super::egocentric`]).
//!
//! Between two rendered log-intensity images each pixel's log intensity is interpolated
//! linearly; an event fires at every crossing of the pixel's own threshold (drawn once per
//! pixel and polarity around the mean), at the interpolated time, unless the pixel fired less
//! than the refractory period before (the level is still updated, so the event is lost, as on
//! a sensor). Background events fire uniformly at a rate per pixel.

use anyhow::{Result, ensure};
use rand::Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;

use crate::events::Event;

/// Added to a linear intensity before the logarithm, so that a black pixel has a finite log
/// and changes in the dark fire fewer events.
pub const LOG_OFFSET: f32 = 0.02;

/// The log intensity the sensor sees of a linear image (`radiance`, 0..1 for white).
pub fn log_intensity(radiance: impl IntoIterator<Item = f32>) -> Vec<f32> {
    radiance
        .into_iter()
        .map(|x| (x + LOG_OFFSET).ln())
        .collect()
}

/// The sensor's pixel model.
#[derive(Debug, Clone, Copy)]
pub struct SensorOptions {
    /// Mean log-intensity contrast threshold (ON and OFF).
    pub threshold: f64,
    /// Per-pixel standard deviation of the threshold.
    pub threshold_sigma: f64,
    /// Refractory period, microseconds.
    pub refractory_us: f64,
    /// Background events per pixel per second.
    pub noise_hz: f64,
}

/// Per-pixel state.
struct Pixel {
    level: f32,
    c_on: f32,
    c_off: f32,
    last_us: f64,
}

/// A simulated sensor: its pixels' thresholds and levels and the last image it saw.
pub struct Sensor {
    width: usize,
    opts: SensorOptions,
    pixels: Vec<Pixel>,
    prev: Vec<f32>,
}

impl Sensor {
    /// A sensor of `width` columns whose pixels start at the levels of `first` (a log-intensity
    /// image, row-major); the thresholds are drawn from `rng`, ON then OFF, pixel by pixel.
    pub fn new<R: Rng>(
        width: usize,
        first: Vec<f32>,
        opts: &SensorOptions,
        rng: &mut R,
    ) -> Result<Self> {
        ensure!(
            opts.threshold > 0.0 && opts.threshold_sigma >= 0.0,
            "the contrast threshold must be positive"
        );
        ensure!(
            width > 0 && first.len().is_multiple_of(width),
            "an image of {} pixels is not {width} columns wide",
            first.len()
        );
        let thr = Normal::new(opts.threshold, opts.threshold_sigma.max(1e-12))?;
        let pixels = first
            .iter()
            .map(|&l| Pixel {
                level: l,
                c_on: thr.sample(rng).max(0.01) as f32,
                c_off: thr.sample(rng).max(0.01) as f32,
                last_us: f64::NEG_INFINITY,
            })
            .collect();
        Ok(Self {
            width,
            opts: *opts,
            pixels,
            prev: first,
        })
    }

    /// Advance from the last image (at `ta_us`) to `cur` at `tb_us` (microseconds after
    /// `t0_us`; `None`: the scene did not change, so only noise fires) and append the events,
    /// in time order, to `out`.
    pub fn step<R: Rng>(
        &mut self,
        cur: Option<Vec<f32>>,
        ta_us: f64,
        tb_us: f64,
        t0_us: i64,
        rng: &mut R,
        out: &mut Vec<Event>,
    ) {
        let refractory = self.opts.refractory_us;
        let mut fired: Vec<(f64, u32, bool)> = match &cur {
            None => Vec::new(),
            Some(cur) => self
                .pixels
                .par_iter_mut()
                .zip(self.prev.par_iter().zip(cur.par_iter()))
                .enumerate()
                .flat_map_iter(|(i, (px, (&la, &lb)))| {
                    let mut out = Vec::new();
                    let d = lb - la;
                    if d != 0.0 {
                        loop {
                            let (next, on) = if lb - px.level >= px.c_on {
                                (px.level + px.c_on, true)
                            } else if px.level - lb >= px.c_off {
                                (px.level - px.c_off, false)
                            } else {
                                break;
                            };
                            px.level = next;
                            let f = ((next - la) / d).clamp(0.0, 1.0) as f64;
                            let te = ta_us + f * (tb_us - ta_us);
                            if te - px.last_us >= refractory {
                                px.last_us = te;
                                out.push((te, i as u32, on));
                            }
                        }
                    }
                    out
                })
                .collect(),
        };
        let n_px = self.pixels.len();
        let noise = self.opts.noise_hz * n_px as f64 * (tb_us - ta_us) * 1e-6;
        let n = rand_distr::Poisson::new(noise.max(1e-9))
            .map(|p| p.sample(rng) as usize)
            .unwrap_or(0);
        for _ in 0..n {
            fired.push((
                rng.random_range(ta_us..tb_us.max(ta_us + 1e-3)),
                rng.random_range(0..n_px as u32),
                rng.random_bool(0.5),
            ));
        }
        fired.sort_by(|a, b| a.0.total_cmp(&b.0));
        let w = self.width as u32;
        out.extend(fired.into_iter().map(|(te, i, on)| Event {
            t_us: t0_us + te.floor() as i64,
            x: (i % w) as i16,
            y: (i / w) as i16,
            on,
        }));
        if let Some(cur) = cur {
            self.prev = cur;
        }
    }
}
