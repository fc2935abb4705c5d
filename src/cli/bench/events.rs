//! `bench events`: decoding and LNES, and the synthetic recordings the other benchmarks read.

use super::*;

/// The next state of a xorshift64 generator (the benchmarks' seeded synthetic data).
pub(super) fn xorshift(s: &mut u64) -> u64 {
    *s ^= *s << 13;
    *s ^= *s >> 7;
    *s ^= *s << 17;
    *s
}

/// A 640x480 event at `t_us` from random bits: x, y and polarity from different bit ranges.
pub(super) fn event_from_bits(r: u64, t_us: i64) -> crate::events::Event {
    crate::events::Event {
        t_us,
        x: (r % 640) as i16,
        y: ((r >> 20) % 480) as i16,
        on: (r >> 40) & 1 == 1,
    }
}

pub(super) fn bench_events(
    n: usize,
    repeats: usize,
    recording: Option<&std::path::Path>,
) -> Result<()> {
    use crate::events::Event;
    use crate::events::aedat4::{Aedat4Reader, Compression, write_aedat4};
    use crate::events::lnes::{LnesSpec, LnesWriter, Stride, WindowCutter, windows};
    use std::io::Read;
    if repeats == 0 || n == 0 {
        bail!("--events and --repeats must be at least 1");
    }
    let mut s = 0x9e37_79b9u64;
    let mut t = 0i64;
    let events: Vec<Event> = (0..n)
        .map(|_| {
            let r = xorshift(&mut s);
            t += (r % 3) as i64 / 2;
            event_from_bits(r, t)
        })
        .collect();
    let file = write_aedat4(&events, (640, 480), Compression::Lz4, 8192)?;
    // The packets' compressed bytes, for the baseline.
    let packets = crate::events::aedat4::packet_payloads(&file)?;
    let spec = LnesSpec::eventego3d();
    let mut frame = vec![0.0f32; spec.len()];
    let meps = |f: &mut dyn FnMut() -> usize| -> Vec<f64> {
        (0..repeats)
            .map(|_| {
                let t = std::time::Instant::now();
                let k = f();
                std::hint::black_box(k);
                n as f64 / t.elapsed().as_secs_f64() / 1e6
            })
            .collect()
    };
    let base = meps(&mut || {
        let mut buf = Vec::new();
        packets
            .iter()
            .map(|p| {
                buf.clear();
                lz4_flex::frame::FrameDecoder::new(*p)
                    .read_to_end(&mut buf)
                    .expect("valid")
            })
            .sum()
    });
    let lz4_own = meps(&mut || {
        let mut buf = Vec::new();
        packets
            .iter()
            .map(|p| {
                crate::events::lz4::decode_frames_into(p, &mut buf, usize::MAX).expect("valid")
            })
            .sum()
    });
    // Streaming, as `hmdkit run`'s reader does: one packet's events at a time.
    let dec = meps(&mut || {
        let mut r = Aedat4Reader::new(&file[..]).expect("valid");
        let (mut batch, mut k) = (Vec::new(), 0);
        while r.next_packet(&mut batch).expect("valid") {
            k += batch.len();
            batch.clear();
        }
        k
    });
    let ws = windows(&events, &spec, Stride::Window)?;
    let writer = LnesWriter::new(spec);
    let lnes = meps(&mut || {
        ws.iter()
            .map(|(_, r)| writer.frame(&events[r.clone()], &mut frame) as usize)
            .sum()
    });
    // Decode + LNES as `run`'s reader does it, over `bytes` until `n` events have passed.
    let decode_lnes = |bytes: &[u8]| -> usize {
        let (mut events, mut windows) = (0usize, 0usize);
        while events < n {
            let mut r = Aedat4Reader::new(bytes).expect("valid");
            let spec = LnesSpec {
                sensor: r.sensor_size().unwrap_or(spec.sensor),
                ..spec
            };
            let mut cutter = WindowCutter::new(spec, Stride::Window).expect("positive window");
            let writer = LnesWriter::new(spec);
            let mut emit = |_end: i64, w: &[Event]| {
                // A fresh frame per window, as `run`'s reader sends each one to the model.
                let mut f = vec![0.0f32; spec.len()];
                windows += writer.frame_on_zeros(w, &mut f) as usize;
                std::hint::black_box(&f);
                Ok(())
            };
            let before = events;
            while cutter
                .fill(|buf| r.next_packet(buf), &mut emit)
                .expect("valid")
            {}
            cutter.finish(&mut emit).expect("valid");
            events += cutter.events as usize;
            if events == before {
                break;
            }
        }
        std::hint::black_box(windows);
        events
    };
    let both = meps(&mut || decode_lnes(&file));
    let real = match recording {
        Some(p) => {
            let bytes =
                anyhow::Context::with_context(std::fs::read(p), || format!("{}", p.display()))?;
            anyhow::Context::with_context(Aedat4Reader::new(&bytes[..]), || {
                format!("{}", p.display())
            })?;
            // Events per second counted from what was read (whole passes over the file).
            let v: Vec<f64> = (0..repeats)
                .map(|_| {
                    let t = std::time::Instant::now();
                    let k = decode_lnes(&bytes);
                    k as f64 / t.elapsed().as_secs_f64() / 1e6
                })
                .collect();
            Some((p, v))
        }
        None => None,
    };
    say!(
        "events, {n} events ({:.1} s at 640x480, {} windows of 33 ms), LZ4 AEDAT 4 in memory, {repeats} repeats, medians, 1 thread",
        t as f64 * 1e-6,
        ws.len()
    );
    say!("| stage | M events/s | ratio to baseline |\n|---|---|---|");
    let b = median(&base);
    for (name, v) in [
        ("decode (AEDAT 4 -> events)", &dec),
        ("LNES frames of every window", &lnes),
        ("decode + LNES", &both),
    ] {
        say!("| {name} | {:.1} | {:.2} |", median(v), median(v) / b);
    }
    if let Some((p, v)) = &real {
        say!(
            "| decode + LNES of {} (repeated to {n} events) | {:.1} | {:.2} |",
            p.display(),
            median(v),
            median(v) / b
        );
    }
    say!(
        "| LZ4 decompression alone, hmdkit's frame reader (events::lz4) | {:.1} | {:.2} |",
        median(&lz4_own),
        median(&lz4_own) / b
    );
    say!(
        "| baseline: LZ4 decompression of the packets alone, lz4_flex's FrameDecoder | {b:.1} | 1.00 |"
    );
    Ok(())
}

/// 20 000 random 640x480 events per 33 ms, evenly spaced in time, for `windows` windows.
pub(super) fn synthetic_events(windows: i64, s: &mut u64) -> Vec<crate::events::Event> {
    let mut events = Vec::new();
    for k in 0..windows {
        for i in 0..20_000i64 {
            events.push(event_from_bits(
                xorshift(s),
                k * 33_000 + i * 33_000 / 20_000,
            ));
        }
    }
    events
}

/// A synthetic recording of `windows` windows of 33 ms, 20 000 events each, into `path`.
pub(super) fn synthetic_recording(path: &std::path::Path, windows: i64, s: &mut u64) -> Result<()> {
    let events = synthetic_events(windows, s);
    crate::util::write_atomic(
        path,
        &crate::events::aedat4::write_aedat4(
            &events,
            (640, 480),
            crate::events::aedat4::Compression::Lz4,
            8192,
        )?,
    )
}
