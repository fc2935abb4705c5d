//! The authors' `events.h5`: dataset `event`, one row per event with the columns x, y, t (us),
//! p (0/1), frame_index[, mask label]. hmdkit writes int64 rows of 5 columns, chunked, as a
//! stream; it reads any numeric type with 4 to 6 columns, a block of rows at a time.

use std::path::Path;

use anyhow::{Context, Result};
use hdf5_metno as hdf5;

use super::{Event, EventSource};
use crate::error::FileError;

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
    /// Create `path` (atomically: a temporary file renamed on finish).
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

/// Where the sensor size of the events file `h5` is written: `event_meta.json` beside an
/// `events.h5` (the authors' layout), `<stem>.event_meta.json` beside any other name, so that
/// two recordings converted into one folder keep their own sizes. The reader takes that file,
/// else `event_meta.json`.
pub fn meta_path(h5: &std::path::Path) -> std::path::PathBuf {
    match h5.file_stem().and_then(|s| s.to_str()) {
        Some("events") | None => h5.with_file_name("event_meta.json"),
        Some(stem) => h5.with_file_name(format!("{stem}.event_meta.json")),
    }
}

/// A streaming reader of `events.h5` (with `event_meta.json` beside it for the sensor size),
/// through hdf5-reader (pure Rust): corrupt files give errors, never a crash.
pub struct EventsH5Reader {
    ds: hdf5_reader::Dataset,
    rows: usize,
    cols: usize,
    at: usize,
    sensor: Option<(u32, u32)>,
    /// The frame index of each event of the last batch (column 5), when the file has one.
    pub frame_index: Vec<i64>,
    name: String,
    stopped: Option<String>,
}

impl EventsH5Reader {
    /// Open `path` and check the `event` dataset's shape; the error names the file.
    pub fn open(path: &Path) -> Result<Self, FileError> {
        let name = path.display().to_string();
        if let Err(e) = std::fs::metadata(path) {
            return Err(FileError::unreadable(path, e));
        }
        let file = hdf5_reader::Hdf5File::open(path)
            .map_err(|e| FileError::invalid(path, "not a readable HDF5 file", e.to_string()))?;
        let ds = file.dataset("event").map_err(|e| {
            FileError::invalid(
                path,
                "no dataset 'event' (the EventEgo3D++ layout)",
                e.to_string(),
            )
        })?;
        let shape = ds.shape().to_vec();
        if !(shape.len() == 2 && (4..=6).contains(&shape[1])) {
            return Err(FileError::malformed(
                path,
                anyhow::anyhow!(
                    "dataset 'event' has shape {shape:?}, expected N x 4..6 (x, y, t, p[, frame_index, label])"
                ),
            ));
        }
        let rows = usize::try_from(shape[0])
            .map_err(|_| FileError::malformed(path, anyhow::anyhow!("too many rows")))?;
        let shared = path.with_file_name("event_meta.json");
        let sensor = [meta_path(path), shared]
            .iter()
            .find_map(|m| std::fs::read_to_string(m).ok())
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| {
                let (w, h) = (v["width"].as_u64()?, v["height"].as_u64()?);
                Some((u32::try_from(w).ok()?, u32::try_from(h).ok()?))
            })
            .filter(|(w, h)| *w > 0 && *h > 0);
        Ok(Self {
            ds,
            rows,
            cols: shape[1] as usize,
            at: 0,
            sensor,
            frame_index: Vec::new(),
            name,
            stopped: None,
        })
    }

    /// Rows `from..to` as f64, whatever numeric type the file stores (times up to 2^53 us
    /// are exact).
    fn read_rows(&self, from: usize, to: usize) -> Result<Vec<f64>> {
        use hdf5_reader::messages::datatype::Datatype;
        use hdf5_reader::{SliceInfo, SliceInfoElem};
        let sel = SliceInfo {
            selections: vec![
                SliceInfoElem::Slice {
                    start: from as u64,
                    end: to as u64,
                    step: 1,
                },
                SliceInfoElem::Slice {
                    start: 0,
                    end: self.cols as u64,
                    step: 1,
                },
            ],
        };
        fn all<T: hdf5_reader::H5Type + Copy>(
            ds: &hdf5_reader::Dataset,
            sel: &SliceInfo,
            f: impl Fn(T) -> f64,
        ) -> Result<Vec<f64>> {
            let a = ds
                .read_slice::<T>(sel)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            Ok(a.iter().map(|v| f(*v)).collect())
        }
        let ds = &self.ds;
        match ds.dtype() {
            Datatype::FloatingPoint { size: 8, .. } => all::<f64>(ds, &sel, |v| v),
            Datatype::FloatingPoint { size: 4, .. } => all::<f32>(ds, &sel, f64::from),
            Datatype::FixedPoint {
                size: 8,
                signed: true,
                ..
            } => all::<i64>(ds, &sel, |v| v as f64),
            Datatype::FixedPoint {
                size: 8,
                signed: false,
                ..
            } => all::<u64>(ds, &sel, |v| v as f64),
            Datatype::FixedPoint {
                size: 4,
                signed: true,
                ..
            } => all::<i32>(ds, &sel, f64::from),
            Datatype::FixedPoint {
                size: 4,
                signed: false,
                ..
            } => all::<u32>(ds, &sel, f64::from),
            Datatype::FixedPoint {
                size: 2,
                signed: true,
                ..
            } => all::<i16>(ds, &sel, f64::from),
            Datatype::FixedPoint {
                size: 2,
                signed: false,
                ..
            } => all::<u16>(ds, &sel, f64::from),
            Datatype::FixedPoint {
                size: 1,
                signed: true,
                ..
            } => all::<i8>(ds, &sel, f64::from),
            Datatype::FixedPoint {
                size: 1,
                signed: false,
                ..
            } => all::<u8>(ds, &sel, f64::from),
            other => anyhow::bail!("dataset 'event' holds {other:?}, not numbers"),
        }
    }
}

impl EventSource for EventsH5Reader {
    fn sensor_size(&self) -> Option<(u32, u32)> {
        self.sensor
    }

    fn next_batch(&mut self, out: &mut Vec<Event>) -> Result<bool> {
        if self.at >= self.rows || self.stopped.is_some() {
            return Ok(false);
        }
        let end = (self.at + BLOCK).min(self.rows);
        let block = match self.read_rows(self.at, end) {
            Ok(b) if b.len() == (end - self.at) * self.cols => b,
            Ok(b) => {
                self.stopped = Some(format!(
                    "{}: rows {}..{end} read as {} values",
                    self.name,
                    self.at,
                    b.len()
                ));
                return Ok(false);
            }
            Err(e) => {
                // A corrupt block ends the stream at the last good one, with a message.
                self.stopped = Some(format!(
                    "{}: cannot read rows {}..{end}: {e:#}",
                    self.name, self.at
                ));
                return Ok(false);
            }
        };
        self.frame_index.clear();
        for r in block.chunks_exact(self.cols) {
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
        self.stopped.clone()
    }
}
