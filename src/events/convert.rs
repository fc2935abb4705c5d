//! `hmdkit events convert`: any decodable recording to AEDAT 4 or the authors' `events.h5`,
//! streaming.

use std::path::Path;

use anyhow::{Result, bail};

use super::aedat4::{Aedat4Writer, Compression};
use super::h5::EventsH5Writer;

/// What a conversion wrote and dropped.
#[derive(Debug, Clone, Default)]
pub struct Converted {
    /// Sensor size of the output, pixels.
    pub sensor: (u32, u32),
    /// Whether the input declared its sensor size (else the caller's was used).
    pub sensor_declared: bool,
    /// Events written.
    pub written: u64,
    /// Events outside the sensor (dropped).
    pub out_of_sensor: u64,
    /// Events earlier than the one before them (kept, counted).
    pub non_monotonic: u64,
    /// Events with a corrupt timestamp ([`super::MAX_ABS_T_US`]), dropped.
    pub implausible_time: u64,
    /// Events after the last ground-truth frame (frame_index = the number of frames in
    /// events.h5).
    pub after_last_frame: u64,
    /// Why the input ended early, if it did.
    pub stopped: Option<String>,
}

/// The ground-truth frame an event at `t_us` belongs to: the first frame at or after it
/// (`frame_times_us` ascending). After the last frame: the number of frames, one past the
/// end, which the authors' loader looks up in its pose list, fails, and takes as "no
/// annotation" (-1 would be Python's last element: those events would train against the
/// last frame's pose).
pub fn frame_index(t_us: i64, frame_times_us: &[i64]) -> i64 {
    frame_times_us.partition_point(|f| *f < t_us) as i64
}

/// Convert `input` to `output` (`.aedat4` or `.h5`); `sensor` when the input declares none.
/// For `.h5`, the sensor size is written beside the output ([`super::h5::meta_path`]).
pub fn convert(
    input: &Path,
    output: &Path,
    sensor: (u32, u32),
    frame_times_us: Option<&[i64]>,
) -> Result<Converted> {
    convert_source(super::open(input)?, output, sensor, frame_times_us)
}

/// [`convert`] from any source (a file, a live TCP stream, stdin: see `events::open_source`).
pub fn convert_source(
    mut src: Box<dyn super::EventSource>,
    output: &Path,
    sensor: (u32, u32),
    frame_times_us: Option<&[i64]>,
) -> Result<Converted> {
    let ext = output
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    enum Out {
        Aedat(Aedat4Writer<crate::util::AtomicFile>),
        H5(EventsH5Writer),
    }
    let sensor_declared = src.sensor_size().is_some();
    let sensor = src.sensor_size().unwrap_or(sensor);
    let mut out = match ext.as_str() {
        "aedat4" => Out::Aedat(Aedat4Writer::new(
            crate::util::AtomicFile::create(output)?,
            sensor,
            Compression::Lz4,
        )?),
        "h5" | "hdf5" => Out::H5(EventsH5Writer::create(output)?),
        _ => bail!(
            "{}: converts to .aedat4 or .h5 (events.h5)",
            output.display()
        ),
    };
    let mut r = Converted {
        sensor,
        sensor_declared,
        ..Default::default()
    };
    let (mut batch, mut keep) = (Vec::new(), Vec::new());
    let mut last = i64::MIN;
    while src.next_batch(&mut batch)? {
        for e in batch.drain(..) {
            if !e.in_sensor(sensor) {
                r.out_of_sensor += 1;
            } else if e.t_us < last {
                r.non_monotonic += 1;
            } else {
                last = e.t_us;
                keep.push(e);
            }
        }
        match &mut out {
            Out::Aedat(w) => {
                for p in keep.chunks(8192) {
                    w.packet(p)?;
                }
            }
            Out::H5(w) => {
                for e in &keep {
                    let f = match frame_times_us {
                        Some(ft) => {
                            let f = frame_index(e.t_us, ft);
                            r.after_last_frame += u64::from(f as usize == ft.len());
                            f
                        }
                        None => -1,
                    };
                    w.push(e, f)?;
                }
            }
        }
        r.written += keep.len() as u64;
        keep.clear();
    }
    r.out_of_sensor += src.out_of_sensor();
    r.implausible_time = src.implausible_time();
    r.stopped = src.stopped();
    match out {
        Out::Aedat(w) => w.into_inner().finish()?,
        Out::H5(w) => {
            w.finish()?;
            let meta = super::h5::meta_path(output);
            crate::util::write_atomic(
                &meta,
                format!("{{\"height\": {}, \"width\": {}}}\n", sensor.1, sensor.0).as_bytes(),
            )?;
        }
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    #[test]
    fn events_belong_to_the_next_frame() {
        let ft = [100, 200, 300];
        let f: Vec<i64> = [50, 100, 101, 200, 300, 301]
            .iter()
            .map(|t| super::frame_index(*t, &ft))
            .collect();
        assert_eq!(f, vec![0, 0, 1, 1, 2, 3]);
    }
}
