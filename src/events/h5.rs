//! The authors' `events.h5`: dataset `event`, one row per event with the columns x, y, t (us),
//! p (0/1), frame_index[, mask label]. hmdkit writes int64 rows of 5 columns, chunked, as a
//! stream; it reads any numeric type with 4 to 6 columns, a block of rows at a time.

use std::path::Path;

use anyhow::{Context, Result, ensure};
use hdf5_metno as hdf5;

use super::{Event, EventSource};

const BLOCK: usize = 1 << 16;

/// Writes `events.h5` row blocks as they come; the file appears at `path` on
/// [`EventsH5Writer::finish`] (written beside it first).
pub struct EventsH5Writer {
    file: Option<hdf5::File>,
    ds: hdf5::Dataset,
    rows: usize,
    block: Vec<i64>,
    tmp: tempfile::TempPath,
    path: std::path::PathBuf,
}

impl EventsH5Writer {
    pub fn create(path: &Path) -> Result<Self> {
        let tmp = crate::util::temp_beside(path)?.into_temp_path();
        let what = || format!("{}: cannot write HDF5", path.display());
        let file = hdf5::File::create(&tmp).with_context(what)?;
        let ds = file
            .new_dataset::<i64>()
            .chunk((BLOCK, 5))
            .shape((0.., 5))
            .create("event")
            .with_context(what)?;
        Ok(Self {
            file: Some(file),
            ds,
            rows: 0,
            block: Vec::with_capacity(BLOCK * 5),
            tmp,
            path: path.to_path_buf(),
        })
    }

    /// Append one event with the index of the ground-truth frame it belongs to.
    pub fn push(&mut self, e: &Event, frame_index: i64) -> Result<()> {
        self.block
            .extend([e.x as i64, e.y as i64, e.t_us, e.on as i64, frame_index]);
        if self.block.len() == BLOCK * 5 {
            self.flush()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<()> {
        let n = self.block.len() / 5;
        if n == 0 {
            return Ok(());
        }
        let what = || format!("{}: cannot write HDF5", self.path.display());
        self.ds.resize((self.rows + n, 5)).with_context(what)?;
        let view = ndarray::ArrayView2::from_shape((n, 5), &self.block)?;
        self.ds
            .write_slice(view, (self.rows..self.rows + n, ..))
            .with_context(what)?;
        self.rows += n;
        self.block.clear();
        Ok(())
    }

    /// Write the last rows, close the file and rename it into place. Returns the rows written.
    pub fn finish(mut self) -> Result<usize> {
        self.flush()?;
        drop(self.file.take());
        let rows = self.rows;
        let path = self.path.clone();
        self.tmp
            .persist(&path)
            .map_err(|e| e.error)
            .with_context(|| format!("{}: cannot rename into place", path.display()))?;
        Ok(rows)
    }
}

/// A streaming reader of `events.h5` (with `event_meta.json` beside it for the sensor size).
pub struct EventsH5Reader {
    ds: hdf5::Dataset,
    rows: usize,
    cols: usize,
    at: usize,
    sensor: Option<(u32, u32)>,
    /// The frame index of each event of the last batch (column 5), when the file has one.
    pub frame_index: Vec<i64>,
    name: String,
}

impl EventsH5Reader {
    pub fn open(path: &Path) -> Result<Self> {
        let name = path.display().to_string();
        let file =
            hdf5::File::open(path).with_context(|| format!("{name}: not a readable HDF5 file"))?;
        let ds = file
            .dataset("event")
            .with_context(|| format!("{name}: no dataset 'event' (the EventEgo3D++ layout)"))?;
        let shape = ds.shape();
        ensure!(
            shape.len() == 2 && (4..=6).contains(&shape[1]),
            "{name}: dataset 'event' has shape {shape:?}, expected N x 4..6 (x, y, t, p[, frame_index, label])"
        );
        let sensor = path
            .parent()
            .map(|d| d.join("event_meta.json"))
            .and_then(|m| std::fs::read_to_string(m).ok())
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| Some((v["width"].as_u64()? as u32, v["height"].as_u64()? as u32)));
        Ok(Self {
            ds,
            rows: shape[0],
            cols: shape[1],
            at: 0,
            sensor,
            frame_index: Vec::new(),
            name,
        })
    }
}

impl EventSource for EventsH5Reader {
    fn sensor_size(&self) -> Option<(u32, u32)> {
        self.sensor
    }

    fn next_batch(&mut self, out: &mut Vec<Event>) -> Result<bool> {
        if self.at >= self.rows {
            return Ok(false);
        }
        let end = (self.at + BLOCK).min(self.rows);
        // Read as f64 (any stored numeric type converts); times up to 2^53 us are exact.
        let block = self
            .ds
            .read_slice_2d::<f64, _>((self.at..end, ..))
            .with_context(|| format!("{}: cannot read rows {}..{end}", self.name, self.at))?;
        self.frame_index.clear();
        for r in block.rows() {
            out.push(Event {
                t_us: r[2] as i64,
                x: r[0] as i16,
                y: r[1] as i16,
                on: r[3] > 0.5,
            });
            if self.cols >= 5 {
                self.frame_index.push(r[4] as i64);
            }
        }
        self.at = end;
        Ok(true)
    }

    fn stopped(&self) -> Option<String> {
        None
    }
}
