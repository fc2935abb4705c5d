//! Event augmentation (the paper's background-event mixing): a real recording's events are
//! mixed into the synthetic stream wherever the rendered body does not cover the pixel, so
//! that a network trained on synthetic data sees real background activity around the body.
//!
//! The recording is streamed, its time shifted to the sequence's start, and replayed from its
//! beginning again when it is shorter than the sequence.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};

use crate::error::FileError;
use crate::events::{Event, EventSource};

/// A background recording being replayed.
pub struct Background {
    path: PathBuf,
    sensor: (u32, u32),
    src: Box<dyn EventSource>,
    batch: Vec<Event>,
    at: usize,
    /// The recording's first timestamp, microseconds.
    first_us: Option<i64>,
    /// The last timestamp seen in this replay, microseconds.
    last_us: i64,
    /// Added to a replayed time (after subtracting `first_us`): the length of the replays
    /// before this one.
    shift_us: i64,
    replays: usize,
    /// Events mixed in.
    pub mixed: usize,
}

impl Background {
    /// Open `path` for a sensor of `sensor` pixels; a recording declaring another size is an
    /// error naming the file.
    pub fn open(path: &Path, sensor: (u32, u32)) -> Result<Self, FileError> {
        let src = crate::events::open(path)?;
        if let Some(s) = src.sensor_size()
            && s != sensor
        {
            return Err(FileError::invalid(
                path,
                "cannot be the background of this camera",
                format!(
                    "its sensor is {}x{}, the camera's {}x{}",
                    s.0, s.1, sensor.0, sensor.1
                ),
            ));
        }
        Ok(Self {
            path: path.to_path_buf(),
            sensor,
            src,
            batch: Vec::new(),
            at: 0,
            first_us: None,
            last_us: i64::MIN,
            shift_us: 0,
            replays: 0,
            mixed: 0,
        })
    }

    /// The next event of the replayed stream (time on the sequence's clock), if any.
    fn next(&mut self) -> Result<Option<Event>> {
        loop {
            if self.at < self.batch.len() {
                let mut e = self.batch[self.at];
                self.at += 1;
                let first = *self.first_us.get_or_insert(e.t_us);
                self.last_us = self.last_us.max(e.t_us);
                e.t_us = e.t_us - first + self.shift_us;
                return Ok(Some(e));
            }
            self.batch.clear();
            self.at = 0;
            if self.src.next_batch(&mut self.batch)? {
                continue;
            }
            if let Some(why) = self.src.stopped() {
                bail!("{}: {why}", self.path.display());
            }
            // The end: replay from the start, after this replay's length.
            let Some(first) = self.first_us else {
                bail!(
                    "{}: the background recording holds no events",
                    self.path.display()
                );
            };
            self.replays += 1;
            if self.replays > 100_000 {
                return Ok(None);
            }
            self.shift_us += self.last_us - first + 1;
            self.last_us = i64::MIN;
            self.src = crate::events::open(&self.path)?;
        }
    }

    /// Append to `out` the events before `t_end_us` (sequence clock) at pixels `covered`
    /// does not mark as body (coverage below one half; row-major, the sensor's size).
    pub fn mix(&mut self, t_end_us: i64, covered: &[f32], out: &mut Vec<Event>) -> Result<()> {
        let (w, h) = self.sensor;
        loop {
            let Some(e) = self.next()? else {
                return Ok(());
            };
            if e.t_us >= t_end_us {
                // Too late for this call: put it back (it is the batch's last read event).
                self.at -= 1;
                return Ok(());
            }
            let inside = e.x >= 0 && e.y >= 0 && (e.x as u32) < w && (e.y as u32) < h;
            if inside && covered[e.y as usize * w as usize + e.x as usize] < 0.5 {
                out.push(e);
                self.mixed += 1;
            }
        }
    }
}
