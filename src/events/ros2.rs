//! ROS 2 bags in MCAP (rosbag2's `mcap` storage, CDR messages): `event_camera_msgs/EventPacket`
//! (encodings `evt3`, `libcaer_cmp`, `libcaer`, `mono`) and the per-event struct arrays
//! `dvs_msgs/EventArray` (also `dv_ros2_msgs` and `prophesee_event_msgs`). The first topic that
//! carries events is read; times are normalised to microseconds (the sensor clock of
//! `time_base` for EventPacket, the event stamps for EventArray).

use std::collections::HashMap;
use std::io::BufReader;
use std::path::Path;

use anyhow::{Context, Result, bail, ensure};

use super::evt3::Evt3Decoder;
use super::{Event, EventSource};
use crate::error::FileError;

/// Little-endian CDR, alignment counted from the end of the 4-byte encapsulation header.
struct Cdr<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Cdr<'a> {
    fn new(b: &'a [u8]) -> Result<Self> {
        ensure!(b.len() >= 4, "a CDR message shorter than its header");
        ensure!(
            b[1] == 1 && b[0] == 0,
            "not little-endian CDR (encapsulation {:02x}{:02x})",
            b[0],
            b[1]
        );
        Ok(Self { b: &b[4..], at: 0 })
    }
    fn align(&mut self, n: usize) {
        self.at = self.at.div_ceil(n) * n;
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self.at.checked_add(n).filter(|e| *e <= self.b.len());
        let end =
            end.with_context(|| format!("a CDR message truncated at byte {}", self.at + 4))?;
        let s = &self.b[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16> {
        self.align(2);
        Ok(u16::from_le_bytes(self.take(2)?.try_into()?))
    }
    fn u32(&mut self) -> Result<u32> {
        self.align(4);
        Ok(u32::from_le_bytes(self.take(4)?.try_into()?))
    }
    fn u64(&mut self) -> Result<u64> {
        self.align(8);
        Ok(u64::from_le_bytes(self.take(8)?.try_into()?))
    }
    fn string(&mut self) -> Result<&'a [u8]> {
        let n = self.u32()? as usize;
        let s = self.take(n)?;
        Ok(s.strip_suffix(&[0]).unwrap_or(s))
    }
    /// `std_msgs/Header`: stamp (sec, nanosec) and frame_id.
    fn header(&mut self) -> Result<()> {
        self.u32()?;
        self.u32()?;
        self.string()?;
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Packet,
    Array,
}

fn kind_of(schema: &str) -> Option<Kind> {
    match schema {
        "event_camera_msgs/msg/EventPacket" => Some(Kind::Packet),
        "dvs_msgs/msg/EventArray"
        | "dv_ros2_msgs/msg/EventArray"
        | "prophesee_event_msgs/msg/EventArray" => Some(Kind::Array),
        _ => None,
    }
}

/// Decoder state of one topic (evt3 and libcaer_cmp carry state across packets).
#[derive(Default)]
struct TopicState {
    evt3: Option<Evt3Decoder>,
    cmp_x: u16,
    cmp_base_y: u16,
    cmp_polarity: bool,
}

/// Append the events of one CDR `EventPacket`; returns the declared `(width, height)`.
fn decode_packet(
    data: &[u8],
    st: &mut TopicState,
    out: &mut Vec<Event>,
    dropped: &mut u64,
) -> Result<(u32, u32)> {
    let mut c = Cdr::new(data)?;
    c.header()?;
    let height = c.u32()?;
    let width = c.u32()?;
    let _seq = c.u64()?;
    let time_base = c.u64()?;
    let encoding = String::from_utf8_lossy(c.string()?).into_owned();
    let big = c.u8()? != 0;
    let n = c.u32()? as usize;
    let bytes = c.take(n)?;
    ensure!(!big, "big-endian event payloads are not supported");
    let mut push = |t_ns: u64, x: u32, y: u32, on: bool, out: &mut Vec<Event>| {
        if x >= width || y >= height {
            *dropped += 1;
        } else {
            out.push(Event {
                t_us: (t_ns / 1000) as i64,
                x: x as i16,
                y: y as i16,
                on,
            });
        }
    };
    match encoding.as_str() {
        "evt3" => {
            let d = st
                .evt3
                .get_or_insert_with(|| Evt3Decoder::new(Some((width, height))));
            d.decode(bytes, out);
            *dropped += std::mem::take(&mut d.out_of_sensor);
        }
        "mono" => {
            for w in bytes.chunks_exact(8) {
                let w = u64::from_le_bytes(w.try_into()?);
                let t = time_base + (w & 0xffff_ffff);
                push(
                    t,
                    ((w >> 32) & 0xffff) as u32,
                    ((w >> 48) & 0x7fff) as u32,
                    w >> 63 == 1,
                    out,
                );
            }
        }
        "libcaer" => {
            let (mut high, mut last) = (time_base, 0u64);
            for e in bytes.chunks_exact(8) {
                let data = u32::from_le_bytes(e[0..4].try_into()?);
                let low = i32::from_le_bytes(e[4..8].try_into()?) as u32 as u64;
                if low < last {
                    high += (1u64 << 31) * 1000;
                }
                last = low;
                let (x, y, on) = (
                    (data >> 17) & 0x7fff,
                    (data >> 2) & 0x7fff,
                    (data >> 1) & 1 == 1,
                );
                push(high + low * 1000, x, y, on, out);
            }
        }
        "libcaer_cmp" => {
            let (mut high, mut low) = (0u64, 0u64);
            for w in bytes.chunks_exact(2) {
                let w = u16::from_le_bytes([w[0], w[1]]);
                let (code, v) = (w >> 12, w & 0x0fff);
                let t = || time_base + (high | low) * 1000;
                match code {
                    0 => high = (v as u64) << 12,
                    1 => low = v as u64,
                    2 => st.cmp_x = v & 0x07ff,
                    3 => push(
                        t(),
                        st.cmp_x as u32,
                        (v & 0x07ff) as u32,
                        v & 0x0800 != 0,
                        out,
                    ),
                    4 => {
                        st.cmp_base_y = v & 0x07ff;
                        st.cmp_polarity = v & 0x0800 != 0;
                    }
                    5 => {
                        for i in 0..8 {
                            if v & (1 << i) != 0 {
                                push(
                                    t(),
                                    st.cmp_x as u32,
                                    (st.cmp_base_y + i) as u32,
                                    st.cmp_polarity,
                                    out,
                                );
                            }
                        }
                        st.cmp_base_y += 8;
                    }
                    _ => {}
                }
            }
        }
        other => bail!(
            "EventPacket encoding {other:?} is not supported (evt3, libcaer_cmp, libcaer, mono)"
        ),
    }
    Ok((width, height))
}

/// Append the events of one CDR `EventArray` (dvs_msgs layout); returns `(width, height)`.
fn decode_array(data: &[u8], out: &mut Vec<Event>, dropped: &mut u64) -> Result<(u32, u32)> {
    let mut c = Cdr::new(data)?;
    c.header()?;
    let height = c.u32()?;
    let width = c.u32()?;
    let n = c.u32()? as usize;
    ensure!(n <= c.b.len(), "an EventArray claims {n} events");
    for _ in 0..n {
        let x = c.u16()? as u32;
        let y = c.u16()? as u32;
        let sec = c.u32()? as i32 as i64;
        let nsec = c.u32()? as i64;
        let on = c.u8()? != 0;
        if (width > 0 && x >= width) || (height > 0 && y >= height) {
            *dropped += 1;
            continue;
        }
        out.push(Event {
            t_us: sec * 1_000_000 + nsec / 1000,
            x: x as i16,
            y: y as i16,
            on,
        });
    }
    Ok((width, height))
}

/// The longest MCAP record (or chunk, compressed or not) hmdkit reads: 256 MiB. The mcap
/// crate reserves a record's declared length before reading it, so a corrupt length would
/// otherwise ask for exabytes; rosbag2 writes chunks of 4 MiB by default.
pub const MAX_RECORD_BYTES: usize = 256 << 20;

/// A streaming reader of the event topic of a ROS 2 MCAP bag.
pub struct Ros2McapReader {
    messages: mcap::io::MessageReader<BufReader<std::fs::File>>,
    topic: Option<String>,
    states: HashMap<String, TopicState>,
    sensor: Option<(u32, u32)>,
    pending: Vec<Event>,
    /// Events outside the declared sensor size (dropped).
    pub out_of_sensor: u64,
    /// Messages on other topics (ignored).
    pub other_messages: u64,
    stopped: Option<String>,
    name: String,
}

impl Ros2McapReader {
    /// Open `path` and read up to its first event message (for the sensor size).
    pub fn open(path: &Path) -> Result<Self, FileError> {
        let mut r = Self {
            messages: mcap::io::MessageReader::new_with_options(
                super::open_buffered(path)?,
                mcap::sans_io::LinearReaderOptions::default()
                    .with_record_length_limit(MAX_RECORD_BYTES),
            ),
            topic: None,
            states: HashMap::new(),
            sensor: None,
            pending: Vec::new(),
            out_of_sensor: 0,
            other_messages: 0,
            stopped: None,
            name: path.display().to_string(),
        };
        let mut first = Vec::new();
        let got = r
            .read_message(&mut first)
            .map_err(|e| FileError::malformed(path, e))?;
        if !(got || r.stopped.is_some()) {
            return Err(FileError::malformed(
                path,
                anyhow::anyhow!("no event_camera_msgs/EventPacket or dvs_msgs/EventArray messages"),
            ));
        }
        r.pending = first;
        Ok(r)
    }

    /// Decode the next message of the event topic into `out`; `false` at the end.
    fn read_message(&mut self, out: &mut Vec<Event>) -> Result<bool> {
        loop {
            let m = match self.messages.next() {
                None => return Ok(false),
                Some(Err(e)) => {
                    self.stopped = Some(format!("{e}"));
                    return Ok(false);
                }
                Some(Ok(m)) => m,
            };
            let ch = &m.channel;
            let schema = ch.schema.as_ref().map(|s| s.name.as_str()).unwrap_or("");
            let kind = kind_of(schema);
            let mine = match (&self.topic, kind) {
                (_, None) => false,
                (None, Some(_)) => {
                    self.topic = Some(ch.topic.clone());
                    true
                }
                (Some(t), Some(_)) => *t == ch.topic,
            };
            if !mine {
                self.other_messages += 1;
                continue;
            }
            // Named by the caller: `open` as a `FileError`, `next_batch` with the file's name.
            ensure!(
                ch.message_encoding == "cdr",
                "topic {} is encoded as {:?}, not cdr",
                ch.topic,
                ch.message_encoding
            );
            let st = self.states.entry(ch.topic.clone()).or_default();
            let res = match kind {
                Some(Kind::Packet) => decode_packet(&m.data, st, out, &mut self.out_of_sensor),
                _ => decode_array(&m.data, out, &mut self.out_of_sensor),
            };
            match res {
                Ok((w, h)) => {
                    if w > 0 && h > 0 {
                        self.sensor.get_or_insert((w, h));
                    }
                    return Ok(true);
                }
                Err(e) => {
                    self.stopped = Some(format!("message {} on {}: {e:#}", m.sequence, ch.topic));
                    return Ok(false);
                }
            }
        }
    }
}

impl EventSource for Ros2McapReader {
    fn sensor_size(&self) -> Option<(u32, u32)> {
        self.sensor
    }
    fn next_batch(&mut self, out: &mut Vec<Event>) -> Result<bool> {
        if !self.pending.is_empty() {
            out.append(&mut self.pending);
            return Ok(true);
        }
        self.read_message(out).with_context(|| self.name.clone())
    }
    fn stopped(&self) -> Option<String> {
        self.stopped.clone()
    }
    fn out_of_sensor(&self) -> u64 {
        self.out_of_sensor
    }
}
