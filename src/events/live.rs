//! Live event sources: DV's AEDAT 4 network stream over TCP (`tcp://host:port`, optionally
//! reconnecting after a disconnect) and AEDAT 4 or EVT 3.0 bytes on stdin (`-`).

use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

use super::aedat4::Aedat4Reader;
use super::evt3::RawReader;
use super::{Event, EventSource};

/// DV's TCP output (one AEDAT 4 stream, with or without the file's magic line).
pub struct TcpSource {
    addr: String,
    reader: Option<Aedat4Reader<BufReader<TcpStream>>>,
    /// How long to keep trying to reconnect after a disconnect (`None`: end there).
    reconnect: Option<Duration>,
    sensor: Option<(u32, u32)>,
    /// Times the stream was reconnected.
    pub reconnects: u64,
    stopped: Option<String>,
}

fn connect(addr: &str) -> Result<Aedat4Reader<BufReader<TcpStream>>> {
    let s = TcpStream::connect(addr).with_context(|| format!("tcp://{addr}: cannot connect"))?;
    s.set_nodelay(true).ok();
    Aedat4Reader::new_stream(BufReader::with_capacity(1 << 20, s))
        .with_context(|| format!("tcp://{addr}"))
}

impl TcpSource {
    /// Connect to `host:port` and read the stream's header.
    pub fn connect(addr: &str, reconnect: Option<Duration>) -> Result<Self> {
        let reader = connect(addr)?;
        Ok(Self {
            addr: addr.to_string(),
            sensor: reader.sensor_size(),
            reader: Some(reader),
            reconnect,
            reconnects: 0,
            stopped: None,
        })
    }
}

impl EventSource for TcpSource {
    fn sensor_size(&self) -> Option<(u32, u32)> {
        self.sensor
    }

    fn next_batch(&mut self, out: &mut Vec<Event>) -> Result<bool> {
        loop {
            if let Some(r) = &mut self.reader {
                match r.next_packet(out) {
                    Ok(true) => return Ok(true),
                    Ok(false) => {
                        let why = r
                            .stopped
                            .clone()
                            .unwrap_or_else(|| "the server closed the stream".into());
                        self.stopped = Some(format!("tcp://{}: {why}", self.addr));
                    }
                    Err(e) => self.stopped = Some(format!("tcp://{}: {e:#}", self.addr)),
                }
                self.reader = None;
            }
            let Some(wait) = self.reconnect else {
                return Ok(false);
            };
            let deadline = Instant::now() + wait;
            loop {
                match connect(&self.addr) {
                    Ok(r) => {
                        self.reader = Some(r);
                        self.reconnects += 1;
                        break;
                    }
                    Err(_) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(200))
                    }
                    Err(e) => {
                        self.stopped = Some(format!(
                            "{}; no reconnection within {:.0} s ({e:#})",
                            self.stopped.take().unwrap_or_default(),
                            wait.as_secs_f64()
                        ));
                        return Ok(false);
                    }
                }
            }
        }
    }

    fn stopped(&self) -> Option<String> {
        self.stopped.clone()
    }
}

/// Events from stdin: AEDAT 4 (starting with its magic line or, as DV's network stream, with
/// the header) or EVT 3.0 with its `%` header, told apart by the first byte.
pub fn stdin_source() -> Result<Box<dyn EventSource>> {
    let mut r = BufReader::with_capacity(1 << 20, std::io::stdin());
    let first = r.fill_buf().context("stdin: cannot read")?.first().copied();
    match first {
        None => bail!("stdin: no data"),
        Some(b'%') => Ok(Box::new(RawReader::new(r).context("stdin")?)),
        Some(_) => Ok(Box::new(Aedat4Reader::new_stream(r).context("stdin")?)),
    }
}

/// Writes `events` (time-sorted) to `out` as DV's network stream does: the AEDAT 4 header
/// without the file's magic line, then one uncompressed packet per `packet_us` of events,
/// each sent when its last event's time has come on the wall clock (the first event at the
/// call). A loopback stand-in for a camera, for benchmarks and tests of live input.
pub fn serve_dv_stream<W: std::io::Write>(
    out: W,
    events: &[Event],
    sensor: (u32, u32),
    packet_us: i64,
) -> Result<()> {
    /// Drops the magic line the file writer starts with.
    struct AfterMagic<W> {
        out: W,
        skip: usize,
    }
    impl<W: std::io::Write> std::io::Write for AfterMagic<W> {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let n = self.skip.min(buf.len());
            self.skip -= n;
            if n == buf.len() {
                return Ok(n);
            }
            Ok(n + self.out.write(&buf[n..])?)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            self.out.flush()
        }
    }
    let Some(first) = events.first() else {
        return Ok(());
    };
    let out = AfterMagic {
        out,
        skip: super::aedat4::MAGIC.len(),
    };
    let mut w = super::aedat4::Aedat4Writer::new(out, sensor, super::aedat4::Compression::None)?;
    let started = Instant::now();
    let mut rest = events;
    while !rest.is_empty() {
        let end_us = rest[0].t_us.saturating_add(packet_us.max(1));
        let n = rest.partition_point(|e| e.t_us < end_us).max(1);
        let (packet, next) = rest.split_at(n);
        let due = Duration::from_micros((packet[n - 1].t_us - first.t_us).max(0) as u64);
        if let Some(wait) = due.checked_sub(started.elapsed()) {
            std::thread::sleep(wait);
        }
        w.packet(packet)?;
        rest = next;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn served_stream_reads_back_as_sent_and_at_its_pace() {
        // 30 ms of events, 500 per ms, over pixels and both polarities.
        let events: Vec<Event> = (0..15_000i64)
            .map(|i| Event {
                t_us: 1_000_000 + i * 2,
                x: (i % 320) as i16,
                y: (i / 320 % 240) as i16,
                on: i % 3 == 0,
            })
            .collect();
        let started = Instant::now();
        let mut bytes = Vec::new();
        serve_dv_stream(&mut bytes, &events, (320, 240), 1000).unwrap();
        // The last packet waits for its time: the stream spans 30 ms.
        assert!(started.elapsed() >= Duration::from_micros(29_998));
        assert!(!bytes.starts_with(super::super::aedat4::MAGIC));
        let mut r = Aedat4Reader::new_stream(std::io::Cursor::new(bytes)).unwrap();
        assert_eq!(r.sensor_size(), Some((320, 240)));
        let (mut back, mut packets) = (Vec::new(), 0);
        while r.next_packet(&mut back).unwrap() {
            packets += 1;
        }
        assert_eq!(back, events);
        assert_eq!(packets, 30, "one packet per millisecond");
    }
}
