//! Event streams: decoders normalised to [`Event`] (t in microseconds, x, y, polarity), and the
//! summary `hmdkit events info` prints.

pub mod aedat4;
pub mod convert;
pub mod evt3;
pub mod h5;
pub mod live;
pub mod lz4;
pub mod ros2;

use serde::Serialize;

use crate::error::FileError;

/// One event: time in microseconds (Unix time for AEDAT 4), pixel, polarity (`true` = ON).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Event {
    /// Time, microseconds.
    pub t_us: i64,
    /// Column, pixels (0 at the left).
    pub x: i16,
    /// Row, pixels (0 at the top).
    pub y: i16,
    /// Polarity: `true` for a brightness increase (ON).
    pub on: bool,
}

/// A recording opened for buffered reading; the error names the file.
pub fn open_buffered(
    path: &std::path::Path,
) -> Result<std::io::BufReader<std::fs::File>, FileError> {
    let f = std::fs::File::open(path).map_err(|e| FileError::unreadable(path, e))?;
    Ok(std::io::BufReader::new(f))
}

/// The largest timestamp magnitude a decoded event may carry, microseconds (2^53 us: 285
/// years either side of the epoch). Every source [`open`] and [`open_source`] return drops
/// and counts events beyond it (a corrupt file), so that no difference or sum of two event
/// times can overflow an `i64` anywhere downstream (statistics, windows, LNES, pacing).
pub const MAX_ABS_T_US: i64 = 1 << 53;

impl Event {
    /// Whether the time is within [`MAX_ABS_T_US`].
    #[inline]
    pub fn plausible_time(&self) -> bool {
        (-MAX_ABS_T_US..=MAX_ABS_T_US).contains(&self.t_us)
    }

    /// Whether the pixel lies inside a sensor of `(width, height)`.
    #[inline]
    pub fn in_sensor(&self, (w, h): (u32, u32)) -> bool {
        self.x >= 0 && self.y >= 0 && (self.x as u32) < w && (self.y as u32) < h
    }
}

/// What a recording holds.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EventStats {
    /// The sensor size the recording declares, if it does.
    pub sensor: Option<(u32, u32)>,
    /// Events inside the sensor.
    pub events: u64,
    /// ON events among them.
    pub on: u64,
    /// First and last event `(t_us, x, y, on)`.
    pub first: Option<(i64, i16, i16, bool)>,
    /// The last event, as `first`.
    pub last: Option<(i64, i16, i16, bool)>,
    /// Events outside the declared sensor size (dropped, not counted in `events`).
    pub out_of_bounds: u64,
    /// Events with a timestamp beyond [`MAX_ABS_T_US`] (corrupt; dropped, not counted).
    pub implausible_time: u64,
    /// Events earlier than the one before them.
    pub non_monotonic: u64,
    /// Gaps between consecutive events longer than `gap_us`, and the longest, microseconds.
    pub gaps: u64,
    /// The gap threshold, microseconds.
    pub gap_us: i64,
    /// The longest gap, microseconds.
    pub longest_gap_us: i64,
    /// Why decoding stopped early, if it did.
    pub stopped: Option<String>,
}

impl EventStats {
    /// Empty statistics for a sensor of this size, counting gaps over `gap_us`.
    pub fn new(sensor: Option<(u32, u32)>, gap_us: i64) -> Self {
        Self {
            sensor,
            gap_us,
            ..Default::default()
        }
    }

    /// Count `events`; returns the ones inside the sensor.
    pub fn add(&mut self, events: &[Event]) {
        for e in events {
            if let Some(sensor) = self.sensor
                && !e.in_sensor(sensor)
            {
                self.out_of_bounds += 1;
                continue;
            }
            if let Some(l) = self.last {
                let dt = e.t_us - l.0;
                if dt < 0 {
                    self.non_monotonic += 1;
                } else {
                    if dt > self.gap_us {
                        self.gaps += 1;
                    }
                    self.longest_gap_us = self.longest_gap_us.max(dt);
                }
            }
            let rec = (e.t_us, e.x, e.y, e.on);
            self.first.get_or_insert(rec);
            self.last = Some(rec);
            self.events += 1;
            self.on += e.on as u64;
        }
    }
}

/// A decoder that yields events in batches (a packet, a message, a block of bytes).
pub trait EventSource: Send {
    /// The sensor size the source declares, if any.
    fn sensor_size(&self) -> Option<(u32, u32)>;
    /// Append the next batch of events to `out`; `false` at the end.
    fn next_batch(&mut self, out: &mut Vec<Event>) -> anyhow::Result<bool>;
    /// Why the source ended early (truncated or corrupt input), if it did.
    fn stopped(&self) -> Option<String>;
    /// Events the decoder itself dropped for lying outside the declared sensor size.
    fn out_of_sensor(&self) -> u64 {
        0
    }
    /// Events dropped for a timestamp beyond [`MAX_ABS_T_US`].
    fn implausible_time(&self) -> u64 {
        0
    }
}

/// Events already in memory as a source (simulated recordings, tests), in batches of 64 Ki.
pub struct MemorySource {
    events: Vec<Event>,
    at: usize,
    sensor: Option<(u32, u32)>,
}

impl MemorySource {
    /// A source over `events`, in batches.
    pub fn new(events: Vec<Event>, sensor: Option<(u32, u32)>) -> Self {
        Self {
            events,
            at: 0,
            sensor,
        }
    }
}

impl EventSource for MemorySource {
    fn sensor_size(&self) -> Option<(u32, u32)> {
        self.sensor
    }
    fn next_batch(&mut self, out: &mut Vec<Event>) -> anyhow::Result<bool> {
        if self.at >= self.events.len() {
            return Ok(false);
        }
        let end = (self.at + (1 << 16)).min(self.events.len());
        out.extend_from_slice(&self.events[self.at..end]);
        self.at = end;
        Ok(true)
    }
    fn stopped(&self) -> Option<String> {
        None
    }
}

/// A source whose events all have plausible times ([`MAX_ABS_T_US`]): the others are dropped
/// and counted. [`open`] and [`open_source`] wrap every decoder in it.
pub struct PlausibleTimes {
    inner: Box<dyn EventSource>,
    dropped: u64,
}

impl PlausibleTimes {
    /// Wrap `inner`.
    pub fn wrap(inner: Box<dyn EventSource>) -> Box<dyn EventSource> {
        Box::new(Self { inner, dropped: 0 })
    }
}

/// `src` unless the sensor size it declares is outside [`crate::camera::MAX_IMAGE_SIDE`]: the
/// statistics, event images and LNES frames allocate `width x height` cells, so a corrupt
/// header must stop here, named, rather than abort an allocation later.
fn declared_sensor_checked(
    name: &str,
    src: Box<dyn EventSource>,
) -> Result<Box<dyn EventSource>, FileError> {
    if let Some((width, height)) = src.sensor_size()
        && crate::camera::check_image_size((width, height)).is_err()
    {
        return Err(FileError::SensorSize {
            path: name.into(),
            width,
            height,
            max: crate::camera::MAX_IMAGE_SIDE,
        });
    }
    Ok(src)
}

impl EventSource for PlausibleTimes {
    fn sensor_size(&self) -> Option<(u32, u32)> {
        self.inner.sensor_size()
    }
    fn next_batch(&mut self, out: &mut Vec<Event>) -> anyhow::Result<bool> {
        let start = out.len();
        let more = self.inner.next_batch(out)?;
        // Only the events this call appended: `out` may hold earlier ones.
        if !out[start..].iter().all(Event::plausible_time) {
            let mut kept = start;
            for i in start..out.len() {
                if out[i].plausible_time() {
                    out[kept] = out[i];
                    kept += 1;
                }
            }
            self.dropped += (out.len() - kept) as u64;
            out.truncate(kept);
        }
        Ok(more)
    }
    fn stopped(&self) -> Option<String> {
        self.inner.stopped()
    }
    fn out_of_sensor(&self) -> u64 {
        self.inner.out_of_sensor()
    }
    fn implausible_time(&self) -> u64 {
        self.dropped
    }
}

impl<R: std::io::Read + Send> EventSource for aedat4::Aedat4Reader<R> {
    fn sensor_size(&self) -> Option<(u32, u32)> {
        aedat4::Aedat4Reader::sensor_size(self)
    }
    fn next_batch(&mut self, out: &mut Vec<Event>) -> anyhow::Result<bool> {
        self.next_packet(out)
    }
    fn stopped(&self) -> Option<String> {
        self.stopped.clone()
    }
}

/// Open an event source named on the command line: `-` (stdin), `tcp://host:port` (DV's
/// network stream; with `reconnect`, keep trying that long after a disconnect), or a file (see
/// [`open`]). Also says whether the source is live (its reader must never wait for inference).
pub fn open_source(
    name: &str,
    reconnect: Option<std::time::Duration>,
) -> anyhow::Result<(Box<dyn EventSource>, bool)> {
    if name == "-" {
        let src = declared_sensor_checked("stdin", live::stdin_source()?)?;
        return Ok((PlausibleTimes::wrap(src), true));
    }
    if let Some(addr) = name.strip_prefix("tcp://") {
        let tcp = live::TcpSource::connect(addr, reconnect)?;
        let src = declared_sensor_checked(name, Box::new(tcp))?;
        return Ok((PlausibleTimes::wrap(src), true));
    }
    Ok((open(std::path::Path::new(name))?, false))
}

/// Open a recording by its extension as a streaming source: `.aedat4` (AEDAT 4.0), `.raw`
/// (Prophesee EVT 3.0), `.mcap` (ROS 2 bag with event_camera_msgs or dvs_msgs), `.h5` (the authors'
/// `events.h5`).
///
/// ```
/// use hmdkit::events::{Event, aedat4::{Compression, write_aedat4}};
///
/// // 1,000 events of a 64x48 sensor, written as AEDAT 4 (LZ4) and read back in batches.
/// let events: Vec<Event> = (0..1000)
///     .map(|i| Event { t_us: 10 * i, x: (i % 64) as i16, y: (i % 48) as i16, on: i % 2 == 0 })
///     .collect();
/// let dir = tempfile::tempdir()?;
/// let path = dir.path().join("rec.aedat4");
/// std::fs::write(&path, write_aedat4(&events, (64, 48), Compression::Lz4, 256)?)?;
/// let mut src = hmdkit::events::open(&path)?;
/// assert_eq!(src.sensor_size(), Some((64, 48)));
/// let (mut all, mut batch) = (Vec::new(), Vec::new());
/// while src.next_batch(&mut batch)? {
///     all.append(&mut batch);
/// }
/// all.append(&mut batch);
/// assert_eq!(all, events);
/// # Ok::<(), anyhow::Error>(())
/// ```
///
/// Errors are typed ([`FileError`]): a file that cannot be read, an unknown extension, a
/// decoder that stops on the header, a declared sensor size out of range.
pub fn open(path: &std::path::Path) -> Result<Box<dyn EventSource>, FileError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    let decoder: Box<dyn EventSource> = match ext.as_str() {
        "aedat4" => Box::new(aedat4::Aedat4Reader::open(path)?),
        "raw" => Box::new(evt3::RawReader::open(path)?),
        "mcap" => Box::new(ros2::Ros2McapReader::open(path)?),
        "h5" | "hdf5" => Box::new(h5::EventsH5Reader::open(path)?),
        _ => {
            return Err(FileError::UnknownType {
                path: path.to_path_buf(),
                what: "event",
                hint: "unknown event file type (expected .aedat4, .raw, .mcap or .h5)",
            });
        }
    };
    let decoder = declared_sensor_checked(&path.display().to_string(), decoder)?;
    Ok(PlausibleTimes::wrap(decoder))
}

/// Decode a recording (see [`open`]) and summarise it, streaming.
pub fn stats_of_file(path: &std::path::Path, gap_us: i64) -> anyhow::Result<EventStats> {
    stats_of_source(open(path)?, gap_us)
}

/// Summarise any source (see [`open_source`]), streaming.
pub fn stats_of_source(mut r: Box<dyn EventSource>, gap_us: i64) -> anyhow::Result<EventStats> {
    let mut stats = EventStats::new(r.sensor_size(), gap_us);
    let mut buf = Vec::new();
    while r.next_batch(&mut buf)? {
        stats.add(&buf);
        buf.clear();
    }
    stats.stopped = r.stopped();
    stats.out_of_bounds += r.out_of_sensor();
    stats.implausible_time = r.implausible_time();
    Ok(stats)
}
pub mod lnes;
