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
