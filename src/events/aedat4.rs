//! AEDAT 4.0 (iniVation DV; the DVXplorer's native recording format), decoded as a stream:
//! the `#!AER-DAT4.0` magic, a size-prefixed FlatBuffer `IOHeader` (compression, data table
//! position, an XML info node naming the streams), then packets `{i32 stream id, i32 size}` +
//! `size` bytes, one LZ4 or Zstandard frame each when compressed, holding a size-prefixed
//! FlatBuffer `EventPacket` (`EVTS`: a vector of 16-byte `{i64 t_us, i16 x, i16 y, bool on}`).
//! Packets of other streams (IMU, triggers, frames) are skipped. Memory holds one packet.
//!
//! Corrupt input never panics: a truncated or undecodable packet ends the stream with a
//! message ([`Aedat4Reader::stopped`]).

use std::io::Read;
use std::path::Path;

use anyhow::{Context, Result, bail, ensure};

use super::Event;

/// The magic line every AEDAT 4 file starts with.
pub const MAGIC: &[u8] = b"#!AER-DAT4.0\r\n";

/// The most a packet may decompress to (16 M events), so that a corrupt or hostile packet
/// ends the stream with a message instead of claiming unbounded memory.
const MAX_BODY: usize = 1 << 28;

/// How packets are compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// Uncompressed packets.
    None,
    /// LZ4 frames.
    Lz4,
    /// Zstandard frames.
    Zstd,
}

/// One stream of the file's info node.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamInfo {
    /// The stream's id, as packets name it.
    pub id: i32,
    /// FlatBuffer identifier: `EVTS`, `FRME`, `IMUS`, `TRIG`, ...
    pub type_identifier: String,
    /// Sensor size `(width, height)` for event and frame streams.
    pub size: Option<(u32, u32)>,
    /// The recording device's name.
    pub source: Option<String>,
}

/// A little FlatBuffers reader: enough for the tables hmdkit reads.
struct Fb<'a>(&'a [u8]);

impl<'a> Fb<'a> {
    fn u32_at(&self, at: usize) -> Option<u32> {
        Some(u32::from_le_bytes(self.0.get(at..at + 4)?.try_into().ok()?))
    }
    fn u16_at(&self, at: usize) -> Option<u16> {
        Some(u16::from_le_bytes(self.0.get(at..at + 2)?.try_into().ok()?))
    }
    /// Root table position.
    fn root(&self) -> Option<usize> {
        self.u32_at(0).map(|o| o as usize)
    }
    /// Position of field `i` of the table at `t`, if present.
    fn field(&self, t: usize, i: usize) -> Option<usize> {
        let soff = i32::from_le_bytes(self.0.get(t..t + 4)?.try_into().ok()?) as i64;
        let vt = usize::try_from(t as i64 - soff).ok()?;
        let vsize = self.u16_at(vt)? as usize;
        if 4 + 2 * i + 2 > vsize {
            return None;
        }
        match self.u16_at(vt + 4 + 2 * i)? {
            0 => None,
            o => Some(t + o as usize),
        }
    }
    /// The vector (or string) a field points to: its first element and length.
    fn vector(&self, field: usize) -> Option<(usize, usize)> {
        let v = field + self.u32_at(field)? as usize;
        let n = self.u32_at(v)? as usize;
        Some((v + 4, n))
    }
}

/// A streaming AEDAT 4 reader over any byte source.
pub struct Aedat4Reader<R: Read> {
    src: R,
    /// How the file's packets are compressed.
    pub compression: Compression,
    /// The streams the header lists.
    pub streams: Vec<StreamInfo>,
    /// Set when the stream ended early: why (a truncated or corrupt packet).
    pub stopped: Option<String>,
    /// Packets read so far.
    pub packets: usize,
    /// Byte offset of the file's data table (the end of the packets), when the header has one.
    pub data_table_position: Option<u64>,
    pos: u64,
    packet_buf: Vec<u8>,
    /// The decompressed packet is `body[..body_len]` (the LZ4 decoder keeps `body` as long as
    /// the largest packet so far, so that it is zero-filled only as it grows).
    body: Vec<u8>,
    body_len: usize,
}

fn read_exact_or_eof<R: Read>(r: &mut R, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

impl Aedat4Reader<std::io::BufReader<std::fs::File>> {
    /// Open `path` and read its header; the error names the file.
    pub fn open(path: &Path) -> Result<Self, crate::error::FileError> {
        Self::new(super::open_buffered(path)?)
            .map_err(|e| crate::error::FileError::malformed(path, e))
    }
}

impl<R: Read> Aedat4Reader<R> {
    /// Read the magic and the header.
    pub fn new(mut src: R) -> Result<Self> {
        let mut magic = [0u8; 14];
        let n = read_exact_or_eof(&mut src, &mut magic)?;
        ensure!(
            n == 14 && magic == MAGIC,
            "not an AEDAT 4 file (no #!AER-DAT4.0 line)"
        );
        let mut len = [0u8; 4];
        ensure!(
            read_exact_or_eof(&mut src, &mut len)? == 4,
            "the header is truncated"
        );
        Self::after_magic(src, len, MAGIC.len())
    }

    /// A stream with or without the file's magic line: DV's network output starts directly
    /// with the size-prefixed header.
    pub fn new_stream(mut src: R) -> Result<Self> {
        let mut first = [0u8; 4];
        ensure!(
            read_exact_or_eof(&mut src, &mut first)? == 4,
            "the stream ended before its header"
        );
        if first == MAGIC[..4] {
            let mut rest = [0u8; 10];
            ensure!(
                read_exact_or_eof(&mut src, &mut rest)? == 10 && rest == MAGIC[4..],
                "not an AEDAT 4 stream (a broken #!AER-DAT4.0 line)"
            );
            let mut len = [0u8; 4];
            ensure!(
                read_exact_or_eof(&mut src, &mut len)? == 4,
                "the header is truncated"
            );
            return Self::after_magic(src, len, MAGIC.len());
        }
        Self::after_magic(src, first, 0)
    }

    fn after_magic(mut src: R, len: [u8; 4], magic_len: usize) -> Result<Self> {
        let len = u32::from_le_bytes(len) as usize;
        ensure!(len <= 1 << 24, "the header claims {len} bytes");
        let mut h = vec![0u8; len];
        ensure!(
            read_exact_or_eof(&mut src, &mut h)? == len,
            "the header is truncated"
        );
        let fb = Fb(&h);
        let root = fb.root().context("a corrupt header")?;
        let compression = match fb.field(root, 0).and_then(|f| fb.u32_at(f)).unwrap_or(0) {
            0 => Compression::None,
            1 | 2 => Compression::Lz4,
            3 | 4 => Compression::Zstd,
            c => bail!("unknown compression {c} in the header"),
        };
        let data_table_position = fb
            .field(root, 1)
            .and_then(|f| Some(i64::from_le_bytes(h.get(f..f + 8)?.try_into().ok()?)))
            .filter(|p| *p >= 0)
            .map(|p| p as u64);
        let info = fb
            .field(root, 2)
            .and_then(|f| fb.vector(f))
            .and_then(|(at, n)| h.get(at..at + n))
            .map(|b| String::from_utf8_lossy(b).into_owned())
            .unwrap_or_default();
        Ok(Self {
            src,
            compression,
            streams: parse_info(&info)?,
            stopped: None,
            packets: 0,
            data_table_position,
            pos: (magic_len + 4 + len) as u64,
            packet_buf: Vec::new(),
            body: Vec::new(),
            body_len: 0,
        })
    }

    /// The event streams' ids.
    fn event_streams(&self) -> Vec<i32> {
        self.streams
            .iter()
            .filter(|s| s.type_identifier == "EVTS")
            .map(|s| s.id)
            .collect()
    }

    /// The sensor size of the (first) event stream, if the info node gives it.
    pub fn sensor_size(&self) -> Option<(u32, u32)> {
        self.streams
            .iter()
            .find(|s| s.type_identifier == "EVTS")
            .and_then(|s| s.size)
    }

    /// Append the events of the next event packet to `out`; `false` at the end (or when the
    /// stream stopped on a corrupt packet, see [`Self::stopped`]).
    pub fn next_packet(&mut self, out: &mut Vec<Event>) -> Result<bool> {
        let evts = self.event_streams();
        loop {
            if self.stopped.is_some() || self.data_table_position.is_some_and(|p| self.pos >= p) {
                return Ok(false);
            }
            let mut head = [0u8; 8];
            let n = read_exact_or_eof(&mut self.src, &mut head)?;
            if n == 0 {
                return Ok(false);
            }
            if n < 8 {
                self.stopped = Some(format!(
                    "truncated after packet {}: a partial packet header",
                    self.packets
                ));
                return Ok(false);
            }
            let stream = i32::from_le_bytes(head[0..4].try_into().expect("4"));
            let size = i32::from_le_bytes(head[4..8].try_into().expect("4"));
            if !(0..=1 << 26).contains(&size) {
                self.stopped = Some(format!("corrupt packet {} (size {size})", self.packets));
                return Ok(false);
            }
            self.packet_buf.resize(size as usize, 0);
            if read_exact_or_eof(&mut self.src, &mut self.packet_buf)? < size as usize {
                self.stopped = Some(format!(
                    "truncated in packet {} (of {size} bytes)",
                    self.packets
                ));
                return Ok(false);
            }
            self.packets += 1;
            self.pos += 8 + size as u64;
            if !evts.contains(&stream) {
                // The file's data table or another stream (IMU, triggers, frames).
                continue;
            }
            if let Err(e) = self.decompress() {
                self.stopped = Some(format!(
                    "packet {} cannot be decompressed: {e}",
                    self.packets - 1
                ));
                return Ok(false);
            }
            match parse_events(&self.body[..self.body_len], out) {
                Ok(()) => return Ok(true),
                Err(e) => {
                    self.stopped = Some(format!("packet {} is corrupt: {e}", self.packets - 1));
                    return Ok(false);
                }
            }
        }
    }

    fn decompress(&mut self) -> Result<()> {
        self.body_len = match self.compression {
            Compression::Lz4 => {
                super::lz4::decode_frames_into(&self.packet_buf, &mut self.body, MAX_BODY)?
            }
            Compression::None => {
                self.body.clear();
                self.body.extend_from_slice(&self.packet_buf);
                self.body.len()
            }
            Compression::Zstd => {
                self.body.clear();
                let d = ruzstd::decoding::StreamingDecoder::new(&self.packet_buf[..])
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
                d.take(MAX_BODY as u64 + 1).read_to_end(&mut self.body)?;
                ensure!(
                    self.body.len() <= MAX_BODY,
                    "Zstandard content of more than {MAX_BODY} bytes"
                );
                self.body.len()
            }
        };
        Ok(())
    }
}

/// Events of a size-prefixed `EventPacket` FlatBuffer.
fn parse_events(body: &[u8], out: &mut Vec<Event>) -> Result<()> {
    ensure!(body.len() >= 8, "too short");
    let n = u32::from_le_bytes(body[0..4].try_into().expect("4")) as usize;
    let buf = body.get(4..4 + n).context("shorter than its size prefix")?;
    let fb = Fb(buf);
    ensure!(
        buf.get(4..8) == Some(b"EVTS".as_slice()),
        "not an EVTS packet"
    );
    let root = fb.root().context("no root table")?;
    let Some(field) = fb.field(root, 0) else {
        return Ok(()); // an empty packet
    };
    let (at, count) = fb.vector(field).context("a bad element vector")?;
    let bytes = buf
        .get(
            at..at
                .checked_add(count.checked_mul(16).context("too many events")?)
                .context("overflow")?,
        )
        .context("the element vector runs past the packet")?;
    // One reservation, then no capacity check per event (`chunks_exact` has an exact length).
    out.extend(bytes.chunks_exact(16).map(|e| Event {
        t_us: i64::from_le_bytes(e[0..8].try_into().expect("8")),
        x: i16::from_le_bytes(e[8..10].try_into().expect("2")),
        y: i16::from_le_bytes(e[10..12].try_into().expect("2")),
        on: e[12] != 0,
    }));
    Ok(())
}

/// Streams named by the info node: `<node name="outInfo">` holds one `<node name="ID">` per
/// stream with `typeIdentifier`, and an `info` child with `sizeX`/`sizeY` and `source`.
fn parse_info(xml: &str) -> Result<Vec<StreamInfo>> {
    if xml.trim().is_empty() {
        return Ok(Vec::new());
    }
    let doc = roxmltree::Document::parse(xml).context("the header's info node is not XML")?;
    let attr = |n: roxmltree::Node, key: &str| -> Option<String> {
        n.children()
            .find(|c| c.has_tag_name("attr") && c.attribute("key") == Some(key))
            .and_then(|c| c.text())
            .map(str::to_string)
    };
    let mut out = Vec::new();
    for n in doc.descendants().filter(|n| n.has_tag_name("node")) {
        let Some(id) = n.attribute("name").and_then(|s| s.parse::<i32>().ok()) else {
            continue;
        };
        let Some(ty) = attr(n, "typeIdentifier") else {
            continue;
        };
        let info = n
            .children()
            .find(|c| c.has_tag_name("node") && c.attribute("name") == Some("info"));
        let size = info.and_then(|i| {
            Some((
                attr(i, "sizeX")?.parse().ok()?,
                attr(i, "sizeY")?.parse().ok()?,
            ))
        });
        out.push(StreamInfo {
            id,
            type_identifier: ty,
            size,
            source: info.and_then(|i| attr(i, "source")),
        });
    }
    Ok(out)
}

/// A streaming AEDAT 4.0 writer: the header, then one EventPacket per [`Aedat4Writer::packet`]
/// (no data table, as an interrupted recording; readers scan the packets).
pub struct Aedat4Writer<W: std::io::Write> {
    out: W,
    compression: Compression,
}

impl<W: std::io::Write> Aedat4Writer<W> {
    /// Write the magic and the header declaring one event stream of `sensor` size.
    pub fn new(mut out: W, sensor: (u32, u32), compression: Compression) -> Result<Self> {
        let info = format!(
            r#"<dv version="2.0"><node name="outInfo" path="/outInfo/"><node name="0" path="/outInfo/0/"><attr key="compression" type="string">{}</attr><attr key="originalModuleName" type="string">hmdkit</attr><attr key="originalOutputName" type="string">events</attr><attr key="typeDescription" type="string">Array of events (polarity ON/OFF).</attr><attr key="typeIdentifier" type="string">EVTS</attr><node name="info" path="/outInfo/0/info/"><attr key="sizeX" type="int">{}</attr><attr key="sizeY" type="int">{}</attr><attr key="source" type="string">hmdkit</attr></node></node></node></dv>"#,
            match compression {
                Compression::None => "NONE",
                Compression::Lz4 => "LZ4",
                Compression::Zstd => "ZSTD",
            },
            sensor.0,
            sensor.1
        );
        // IOHeader: root table at 16, vtable at 4 (compression, dataTablePosition, infoNode).
        let mut h = Vec::new();
        h.extend(16u32.to_le_bytes());
        for v in [10u16, 20, 4, 8, 16] {
            h.extend(v.to_le_bytes());
        }
        h.extend([0u8; 2]);
        h.extend(12i32.to_le_bytes());
        h.extend(
            match compression {
                Compression::None => 0i32,
                Compression::Lz4 => 1,
                Compression::Zstd => 3,
            }
            .to_le_bytes(),
        );
        h.extend((-1i64).to_le_bytes());
        h.extend(4u32.to_le_bytes());
        h.extend((info.len() as u32).to_le_bytes());
        h.extend(info.as_bytes());
        h.push(0);
        out.write_all(MAGIC)?;
        out.write_all(&(h.len() as u32).to_le_bytes())?;
        out.write_all(&h)?;
        Ok(Self { out, compression })
    }

    /// Write `events` as one packet (nothing for an empty slice).
    pub fn packet(&mut self, events: &[Event]) -> Result<()> {
        if events.is_empty() {
            return Ok(());
        }
        // EventPacket: root table at 16, identifier EVTS, vtable at 8, the vector 4 bytes on.
        let mut b = Vec::with_capacity(28 + 16 * events.len());
        b.extend(16u32.to_le_bytes());
        b.extend(b"EVTS");
        for v in [6u16, 8, 4] {
            b.extend(v.to_le_bytes());
        }
        b.extend([0u8; 2]);
        b.extend(8i32.to_le_bytes());
        b.extend(4u32.to_le_bytes());
        b.extend((events.len() as u32).to_le_bytes());
        for e in events {
            b.extend(e.t_us.to_le_bytes());
            b.extend(e.x.to_le_bytes());
            b.extend(e.y.to_le_bytes());
            b.extend([e.on as u8, 0, 0, 0]);
        }
        let mut raw = (b.len() as u32).to_le_bytes().to_vec();
        raw.extend(b);
        let data = match self.compression {
            Compression::None => raw,
            Compression::Lz4 => {
                let mut w = lz4_flex::frame::FrameEncoder::new(Vec::new());
                std::io::Write::write_all(&mut w, &raw)?;
                w.finish().map_err(|e| anyhow::anyhow!("LZ4: {e}"))?
            }
            Compression::Zstd => ruzstd::encoding::compress_to_vec(
                &raw[..],
                ruzstd::encoding::CompressionLevel::Fastest,
            ),
        };
        self.out.write_all(&0i32.to_le_bytes())?;
        self.out.write_all(&(data.len() as i32).to_le_bytes())?;
        self.out.write_all(&data)?;
        Ok(())
    }

    /// The underlying writer, after the last packet.
    pub fn into_inner(self) -> W {
        self.out
    }
}

/// An AEDAT 4.0 file in memory: `per_packet` events per packet.
pub fn write_aedat4(
    events: &[Event],
    sensor: (u32, u32),
    compression: Compression,
    per_packet: usize,
) -> Result<Vec<u8>> {
    ensure!(per_packet > 0, "packets need at least one event");
    let mut w = Aedat4Writer::new(Vec::new(), sensor, compression)?;
    for chunk in events.chunks(per_packet) {
        w.packet(chunk)?;
    }
    Ok(w.into_inner())
}

/// The packets' payloads (compressed as written) of an AEDAT 4.0 file in memory, in file
/// order: the header is skipped and each packet's 8-byte head (stream id, size) read, nothing
/// decompressed. For timing decompression apart from decoding.
pub fn packet_payloads(file: &[u8]) -> Result<Vec<&[u8]>> {
    ensure!(
        file.starts_with(MAGIC),
        "not an AEDAT 4 file (no {MAGIC:?} line)"
    );
    let le32 = |at: usize| -> Result<u32> {
        let b = file.get(at..at + 4).context("the file is truncated")?;
        Ok(u32::from_le_bytes(b.try_into().expect("4 bytes")))
    };
    let mut at = MAGIC.len() + 4 + le32(MAGIC.len())? as usize;
    let mut out = Vec::new();
    while at < file.len() {
        let size = le32(at + 4)? as usize;
        let body = file
            .get(at + 8..at + 8 + size)
            .with_context(|| format!("packet {} is truncated", out.len()))?;
        out.push(body);
        at += 8 + size;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packet_payloads_are_the_packets_as_written() {
        let events: Vec<Event> = (0..25)
            .map(|i| Event {
                t_us: i,
                x: i as i16,
                y: 1,
                on: i % 2 == 0,
            })
            .collect();
        let file = write_aedat4(&events, (64, 48), Compression::None, 10).unwrap();
        let p = packet_payloads(&file).unwrap();
        // Uncompressed packets: a flatbuffer around 16 bytes per event.
        assert_eq!(p.len(), 3);
        assert!(p[0].len() >= 160 && p[2].len() >= 80 && p[2].len() < p[0].len());
        assert!(packet_payloads(&file[..file.len() - 3]).is_err());
        assert!(packet_payloads(b"not aedat").is_err());
    }

    #[test]
    fn written_files_read_back_in_every_compression() {
        let ev: Vec<Event> = (0..2500)
            .map(|i| Event {
                t_us: 1_000_000 + 3 * i as i64,
                x: (i % 640) as i16,
                y: (i % 480) as i16,
                on: i % 2 == 0,
            })
            .collect();
        for c in [Compression::None, Compression::Lz4, Compression::Zstd] {
            let f = write_aedat4(&ev, (640, 480), c, 1000).unwrap();
            let mut r = Aedat4Reader::new(&f[..]).unwrap();
            assert_eq!((r.compression, r.sensor_size()), (c, Some((640, 480))));
            let mut out = Vec::new();
            while r.next_packet(&mut out).unwrap() {}
            assert_eq!((out, r.stopped, r.packets), (ev.clone(), None, 3), "{c:?}");
        }
    }
}
