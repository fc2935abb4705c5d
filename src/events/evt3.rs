//! Prophesee EVT 3.0: little-endian 16-bit words whose top 4 bits give the type. The decoder
//! is stateful (current y, vector base x and polarity, time high and low) and streams: feed it
//! words in any chunking. Words before the first TIME_HIGH are skipped; a TIME_HIGH below the
//! previous one adds the 2^24 us rollover. `.raw` files start with `% key value` header lines
//! (ending at `% end`) that give the geometry.

use std::io::{BufRead, Read};
use std::path::Path;

use anyhow::Result;

use super::{Event, EventSource};

const ADDR_Y: u16 = 0x0;
const ADDR_X: u16 = 0x2;
const VECT_BASE_X: u16 = 0x3;
const VECT_12: u16 = 0x4;
const VECT_8: u16 = 0x5;
const TIME_LOW: u16 = 0x6;
const TIME_HIGH: u16 = 0x8;

/// The decoder's state between words.
#[derive(Debug, Clone, Default)]
pub struct Evt3Decoder {
    started: bool,
    time_high: u64,
    time_low: u64,
    epoch: u64,
    y: u16,
    base_x: u16,
    polarity: bool,
    /// Sensor size, when known: events outside it are dropped and counted.
    pub sensor: Option<(u32, u32)>,
    /// Events outside `sensor` so far.
    pub out_of_sensor: u64,
}

impl Evt3Decoder {
    /// A decoder for a sensor of this size, if known.
    pub fn new(sensor: Option<(u32, u32)>) -> Self {
        Self {
            sensor,
            ..Default::default()
        }
    }

    fn now_us(&self) -> i64 {
        ((self.epoch << 24) | (self.time_high << 12) | self.time_low) as i64
    }

    fn emit(&mut self, x: u16, out: &mut Vec<Event>) {
        if let Some((w, h)) = self.sensor
            && (x as u32 >= w || self.y as u32 >= h)
        {
            self.out_of_sensor += 1;
            return;
        }
        out.push(Event {
            t_us: self.now_us(),
            x: x as i16,
            y: self.y as i16,
            on: self.polarity,
        });
    }

    /// Decode `bytes` (whole 16-bit words, little endian) into `out`.
    pub fn decode(&mut self, bytes: &[u8], out: &mut Vec<Event>) {
        for w in bytes.chunks_exact(2) {
            let w = u16::from_le_bytes([w[0], w[1]]);
            let (kind, v) = (w >> 12, w & 0x0fff);
            if kind == TIME_HIGH {
                let high = v as u64;
                if self.started && high < self.time_high {
                    self.epoch += 1;
                }
                self.time_high = high;
                self.started = true;
                continue;
            }
            if !self.started {
                continue;
            }
            match kind {
                ADDR_Y => self.y = v & 0x07ff,
                ADDR_X => {
                    self.polarity = v & 0x0800 != 0;
                    self.emit(v & 0x07ff, out);
                }
                VECT_BASE_X => {
                    self.polarity = v & 0x0800 != 0;
                    self.base_x = v & 0x07ff;
                }
                VECT_12 | VECT_8 => {
                    let n = if kind == VECT_12 { 12 } else { 8 };
                    for i in 0..n {
                        if v & (1 << i) != 0 {
                            self.emit(self.base_x.wrapping_add(i), out);
                        }
                    }
                    self.base_x = self.base_x.wrapping_add(n);
                }
                TIME_LOW => self.time_low = v as u64,
                _ => {} // triggers, others, continued words
            }
        }
    }
}

/// A streaming `.raw` (EVT 3.0) file reader.
pub struct RawReader<R: Read> {
    src: R,
    decoder: Evt3Decoder,
    buf: Vec<u8>,
    carry: Option<u8>,
    stopped: Option<String>,
}

/// The sensor size from `.raw` header lines: `% geometry WxH`, or `% format EVT3;height=H;width=W`.
pub fn header_geometry(lines: &[String]) -> Option<(u32, u32)> {
    for l in lines {
        let l = l.trim_start_matches('%').trim();
        if let Some(g) = l.strip_prefix("geometry") {
            let (w, h) = g.trim().split_once('x')?;
            return Some((w.trim().parse().ok()?, h.trim().parse().ok()?));
        }
        if let Some(f) = l.strip_prefix("format") {
            let (mut w, mut h) = (None, None);
            for kv in f.split(';') {
                match kv.trim().split_once('=') {
                    Some(("width", v)) => w = v.trim().parse().ok(),
                    Some(("height", v)) => h = v.trim().parse().ok(),
                    _ => {}
                }
            }
            if let (Some(w), Some(h)) = (w, h) {
                return Some((w, h));
            }
        }
    }
    None
}

impl RawReader<std::io::BufReader<std::fs::File>> {
    /// Open `path` and read its header; the error names the file.
    pub fn open(path: &Path) -> Result<Self, crate::error::FileError> {
        Self::new(super::open_buffered(path)?)
            .map_err(|e| crate::error::FileError::malformed(path, e))
    }
}

impl<R: BufRead> RawReader<R> {
    /// Read the `%` header lines (if any), then stream the words.
    pub fn new(mut src: R) -> Result<Self> {
        let mut lines = Vec::new();
        loop {
            let head = src.fill_buf()?;
            if head.first() != Some(&b'%') {
                break;
            }
            let mut line = Vec::new();
            src.read_until(b'\n', &mut line)?;
            let text = String::from_utf8_lossy(&line).trim_end().to_string();
            let end = text.trim_start_matches('%').trim() == "end";
            lines.push(text);
            if end {
                break;
            }
            anyhow::ensure!(
                lines.len() < 10_000,
                "the header never ends (no % end line)"
            );
        }
        if let Some(evt) = lines
            .iter()
            .find(|l| l.contains("evt ") || l.contains("format"))
        {
            let l = evt.to_ascii_lowercase();
            anyhow::ensure!(
                !(l.contains("evt 2") || l.contains("evt2") || l.contains("evt 2.1")),
                "an EVT 2 recording ({evt}); hmdkit reads EVT 3.0"
            );
        }
        Ok(Self {
            src,
            decoder: Evt3Decoder::new(header_geometry(&lines)),
            buf: vec![0; 1 << 16],
            carry: None,
            stopped: None,
        })
    }
}

impl<R: BufRead + Send> EventSource for RawReader<R> {
    fn sensor_size(&self) -> Option<(u32, u32)> {
        self.decoder.sensor
    }

    fn next_batch(&mut self, out: &mut Vec<Event>) -> Result<bool> {
        let start = usize::from(self.carry.is_some());
        if let Some(b) = self.carry.take() {
            self.buf[0] = b;
        }
        let n = loop {
            match self.src.read(&mut self.buf[start..]) {
                Ok(n) => break n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e.into()),
            }
        };
        let have = start + n;
        if n == 0 {
            if start == 1 {
                self.stopped = Some("the file ends in the middle of a 16-bit word".into());
            }
            return Ok(false);
        }
        let whole = have & !1;
        self.decoder.decode(&self.buf[..whole], out);
        if have > whole {
            self.carry = Some(self.buf[whole]);
        }
        Ok(true)
    }

    fn stopped(&self) -> Option<String> {
        self.stopped.clone()
    }

    fn out_of_sensor(&self) -> u64 {
        self.decoder.out_of_sensor
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Words built from the specification's bit layout, independently of the decoder.
    fn word(kind: u16, v: u16) -> [u8; 2] {
        ((kind << 12) | v).to_le_bytes()
    }

    #[test]
    fn hand_built_words() {
        let mut bytes = Vec::new();
        bytes.extend(word(ADDR_X, 5)); // before any TIME_HIGH: skipped
        bytes.extend(word(TIME_HIGH, 0x001)); // t = 4096
        bytes.extend(word(TIME_LOW, 0x010)); // t = 4096 + 16
        bytes.extend(word(ADDR_Y, 7));
        bytes.extend(word(ADDR_X, 0x0800 | 100)); // ON at (100, 7)
        bytes.extend(word(VECT_BASE_X, 200)); // OFF base 200
        bytes.extend(word(VECT_12, 0b1000_0000_0101)); // 200, 202, 211
        bytes.extend(word(VECT_8, 0b0000_0001)); // 212
        bytes.extend(word(0xA, 0x123)); // trigger: ignored
        bytes.extend(word(TIME_HIGH, 0x000)); // rollover: + 2^24
        bytes.extend(word(ADDR_X, 1));
        let mut d = Evt3Decoder::new(Some((640, 480)));
        let mut out = Vec::new();
        // Any chunking of whole words gives the same events.
        for c in bytes.chunks(4) {
            d.decode(c, &mut out);
        }
        let t = 4096 + 16;
        let ev = |t_us, x, y, on| Event { t_us, x, y, on };
        assert_eq!(
            out,
            vec![
                ev(t, 100, 7, true),
                ev(t, 200, 7, false),
                ev(t, 202, 7, false),
                ev(t, 211, 7, false),
                ev(t, 212, 7, false),
                ev((1 << 24) + 16, 1, 7, false),
            ]
        );
        let mut d = Evt3Decoder::new(Some((100, 480)));
        let mut out = Vec::new();
        d.decode(&bytes, &mut out);
        assert_eq!(d.out_of_sensor, 5);
    }

    #[test]
    fn raw_header_and_odd_tail() {
        let mut file =
            b"% camera_integrator_name Prophesee\n% format EVT3;height=720;width=1280\n% end\n"
                .to_vec();
        file.extend(word(TIME_HIGH, 2));
        file.extend(word(ADDR_Y, 3));
        file.extend(word(ADDR_X, 0x0800 | 4));
        file.push(0x42); // half a word
        let mut r = RawReader::new(std::io::Cursor::new(file)).unwrap();
        assert_eq!(r.sensor_size(), Some((1280, 720)));
        let mut out = Vec::new();
        while r.next_batch(&mut out).unwrap() {}
        assert_eq!(
            out,
            vec![Event {
                t_us: 2 << 12,
                x: 4,
                y: 3,
                on: true
            }]
        );
        assert!(r.stopped().unwrap().contains("16-bit word"));
        assert_eq!(
            header_geometry(&["% geometry 640x480".to_string()]),
            Some((640, 480))
        );
        let evt2 = b"% evt 2.0\n% end\n".to_vec();
        assert!(RawReader::new(std::io::Cursor::new(evt2)).is_err());
    }
}
