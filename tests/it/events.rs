//! AEDAT 4 decoding: the real DVXplorer recording against iniVation's reference figures, files
//! built byte by byte from the format's specification (uncompressed, LZ4, Zstandard), truncated
//! files, and fuzzed bytes.

use crate::common;

use hmdkit::events::aedat4::{Aedat4Reader, MAGIC};
use hmdkit::events::{Event, EventStats, stats_of_file};
use proptest::prelude::*;

/// A size-prefixed FlatBuffer `IOHeader` (compression, dataTablePosition, infoNode).
fn io_header(compression: i32, data_table: i64, info: &str) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend(16u32.to_le_bytes()); // root table at 16
    for v in [10u16, 20, 4, 8, 16] {
        b.extend(v.to_le_bytes()); // vtable at 4
    }
    b.extend([0u8; 2]);
    b.extend(12i32.to_le_bytes()); // table at 16: vtable at 16 - 12
    b.extend(compression.to_le_bytes());
    b.extend(data_table.to_le_bytes());
    b.extend(4u32.to_le_bytes()); // the string 4 bytes on
    b.extend((info.len() as u32).to_le_bytes());
    b.extend(info.as_bytes());
    b.push(0);
    let mut out = (b.len() as u32).to_le_bytes().to_vec();
    out.extend(b);
    out
}

/// A size-prefixed FlatBuffer `EventPacket` (identifier EVTS).
fn event_packet(events: &[Event]) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend(16u32.to_le_bytes());
    b.extend(b"EVTS");
    for v in [6u16, 8, 4] {
        b.extend(v.to_le_bytes());
    }
    b.extend([0u8; 2]);
    b.extend(8i32.to_le_bytes()); // table at 16, vtable at 8
    b.extend(4u32.to_le_bytes()); // vector 4 bytes on
    b.extend((events.len() as u32).to_le_bytes());
    for e in events {
        b.extend(e.t_us.to_le_bytes());
        b.extend(e.x.to_le_bytes());
        b.extend(e.y.to_le_bytes());
        b.push(e.on as u8);
        b.extend([0u8; 3]);
    }
    let mut out = (b.len() as u32).to_le_bytes().to_vec();
    out.extend(b);
    out
}

const INFO: &str = r#"<dv version="2.0"><node name="outInfo" path="/outInfo/"><node name="0" path="/outInfo/0/"><attr key="compression" type="string">LZ4</attr><attr key="typeIdentifier" type="string">EVTS</attr><node name="info" path="/outInfo/0/info/"><attr key="sizeX" type="int">640</attr><attr key="sizeY" type="int">480</attr><attr key="source" type="string">test</attr></node></node><node name="1" path="/outInfo/1/"><attr key="typeIdentifier" type="string">IMUS</attr></node></node></dv>"#;

fn sample_events(n: usize, t0: i64) -> Vec<Event> {
    (0..n)
        .map(|i| Event {
            t_us: t0 + 7 * i as i64,
            x: (i * 37 % 640) as i16,
            y: (i * 11 % 480) as i16,
            on: i % 3 == 0,
        })
        .collect()
}

/// An AEDAT 4 file with the given packets (stream id, events) compressed by `compression`.
fn build_file(compression: i32, packets: &[(i32, Vec<Event>)]) -> Vec<u8> {
    let mut f = MAGIC.to_vec();
    f.extend(io_header(compression, -1, INFO));
    for (stream, ev) in packets {
        let raw = event_packet(ev);
        let data = match compression {
            0 => raw,
            1 => {
                let mut w = lz4_flex::frame::FrameEncoder::new(Vec::new());
                std::io::Write::write_all(&mut w, &raw).unwrap();
                w.finish().unwrap()
            }
            3 => ruzstd::encoding::compress_to_vec(
                &raw[..],
                ruzstd::encoding::CompressionLevel::Fastest,
            ),
            _ => unreachable!(),
        };
        f.extend(stream.to_le_bytes());
        f.extend((data.len() as i32).to_le_bytes());
        f.extend(data);
    }
    f
}

fn decode(bytes: &[u8]) -> (Vec<Event>, Option<String>) {
    let mut r = match Aedat4Reader::new(bytes) {
        Ok(r) => r,
        Err(e) => return (vec![], Some(e.to_string())),
    };
    let mut out = Vec::new();
    while r.next_packet(&mut out).unwrap() {}
    (out, r.stopped)
}

#[test]
fn the_dvxplorer_recording_decodes_to_the_reference_figures() {
    let Some(dir) = common::shared_data("events") else {
        return;
    };
    let s = stats_of_file(&dir.join("dvxplorer_sample.aedat4"), 100_000).unwrap();
    assert_eq!(s.sensor, Some((320, 240)));
    assert_eq!(s.events, 111_954);
    assert_eq!(s.on, 55_023);
    assert_eq!(s.first, Some((1_605_537_493_718_345, 154, 204, false)));
    assert_eq!(s.last, Some((1_605_537_494_308_262, 88, 237, true)));
    assert_eq!(s.stopped, None);
    assert_eq!((s.out_of_bounds, s.non_monotonic), (0, 0));
}

#[test]
fn files_built_from_the_specification_in_every_compression() {
    let packets = vec![
        (0, sample_events(500, 1_000)),
        (1, sample_events(3, 0)),
        (0, sample_events(200, 9_000)),
    ];
    let want: Vec<Event> = packets
        .iter()
        .filter(|p| p.0 == 0)
        .flat_map(|p| p.1.clone())
        .collect();
    for c in [0, 1, 3] {
        let (got, stopped) = decode(&build_file(c, &packets));
        assert_eq!(stopped, None, "compression {c}");
        assert_eq!(
            got, want,
            "compression {c}: the IMU stream is skipped, events kept in order"
        );
    }
    let file = build_file(1, &packets);
    let r = Aedat4Reader::new(&file[..]).unwrap();
    assert_eq!(r.sensor_size(), Some((640, 480)));
    assert_eq!(r.streams.len(), 2);
}

#[test]
fn files_written_by_inivations_dv_processing() {
    let Some(py) = common::python_with(&["dv_processing"]) else {
        eprintln!(
            "\n*** SKIPPED: dv-processing (pip install dv-processing) not found; this cross-check needs it ***\n"
        );
        return;
    };
    let ev = sample_events(3500, 1_700_000_000_000_000);
    let t = common::tmp();
    let json: Vec<[i64; 4]> = ev
        .iter()
        .map(|e| [e.t_us, e.x as i64, e.y as i64, e.on as i64])
        .collect();
    std::fs::write(
        t.path().join("ev.json"),
        serde_json::to_string(&json).unwrap(),
    )
    .unwrap();
    for comp in ["NONE", "LZ4", "LZ4_HIGH", "ZSTD", "ZSTD_HIGH"] {
        let f = t.path().join(format!("{comp}.aedat4"));
        let st = std::process::Command::new(&py)
            .arg(common::root().join("tools/aedat4_write.py"))
            .arg(&f)
            .arg(comp)
            .arg(t.path().join("ev.json"))
            .status()
            .unwrap();
        assert!(st.success(), "{comp}: the writer failed");
        let mut r = Aedat4Reader::open(&f).unwrap();
        assert_eq!(r.sensor_size(), Some((640, 480)), "{comp}");
        let mut got = Vec::new();
        while r.next_packet(&mut got).unwrap() {}
        assert_eq!(r.stopped, None, "{comp}");
        assert_eq!(got, ev, "{comp}");
    }
}

#[test]
fn truncated_files_end_at_the_last_good_packet_with_a_message() {
    let packets = vec![
        (0, sample_events(100, 0)),
        (0, sample_events(100, 10_000)),
        (0, sample_events(100, 20_000)),
    ];
    let full = build_file(1, &packets);
    let (all, _) = decode(&full);
    assert_eq!(all.len(), 300);
    for cut in [full.len() - 1, full.len() - 30, full.len() / 2, 40, 10] {
        let (got, stopped) = decode(&full[..cut]);
        assert!(
            got.len() < 300 && got.len() % 100 == 0,
            "cut {cut}: {} events",
            got.len()
        );
        assert_eq!(&all[..got.len()], &got[..]);
        assert!(stopped.is_some(), "cut {cut}: the early end is reported");
    }
    // Through the file API and the command line as well.
    let t = common::tmp();
    let p = t.path().join("cut.aedat4");
    std::fs::write(&p, &full[..full.len() - 5]).unwrap();
    let s = stats_of_file(&p, 100_000).unwrap();
    assert_eq!(s.events, 200);
    assert!(
        s.stopped.as_deref().unwrap().contains("truncated"),
        "{:?}",
        s.stopped
    );
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hmdkit"))
        .args(["events", "info", p.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cut.aedat4: decoding stopped early"));
}

#[test]
fn out_of_sensor_and_non_monotonic_events_are_counted() {
    let mut ev = sample_events(10, 100);
    ev[3].x = 700; // outside 640x480
    ev[6].t_us = 50; // earlier than its predecessor
    let mut s = EventStats::new(Some((640, 480)), 1_000);
    s.add(&ev);
    assert_eq!((s.events, s.out_of_bounds, s.non_monotonic), (9, 1, 1));
    let e = Aedat4Reader::new(&b"#!AER-DAT3.1\r\nrest"[..])
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("not an AEDAT 4 file"), "{e}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    /// Random bytes after a valid header, and random corruption of a valid file: no panic.
    #[test]
    fn fuzzed_input_never_panics(
        tail in proptest::collection::vec(any::<u8>(), 0..600),
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8),
        c in prop_oneof![Just(0), Just(1), Just(3)],
    ) {
        let mut f = MAGIC.to_vec();
        f.extend(io_header(c, -1, INFO));
        f.extend(&tail);
        let _ = decode(&f);
        let mut g = build_file(c, &[(0, sample_events(40, 0)), (0, sample_events(40, 500))]);
        for (at, v) in flips {
            let n = g.len();
            g[at % n] ^= v | 1;
        }
        let _ = decode(&g);
    }
}

/// LNES frames of non-overlapping windows against tools/lnes_reference.py (numpy).
fn lnes_against_reference(events: &[Event], sensor: (u32, u32), py: &str) -> (usize, f32) {
    use hmdkit::events::lnes::{LnesSpec, Stride, lnes_frame, windows};
    let t = common::tmp();
    let mut bin = Vec::with_capacity(events.len() * 13);
    for e in events {
        bin.extend(e.t_us.to_le_bytes());
        bin.extend(e.x.to_le_bytes());
        bin.extend(e.y.to_le_bytes());
        bin.push(e.on as u8);
    }
    std::fs::write(t.path().join("ev.bin"), bin).unwrap();
    let out = t.path().join("ref.npy");
    let st = std::process::Command::new(py)
        .arg(common::root().join("tools/lnes_reference.py"))
        .arg(t.path().join("ev.bin"))
        .args([sensor.0.to_string(), sensor.1.to_string(), "33000".into()])
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success(), "the reference failed");
    let bytes = std::fs::read(&out).unwrap();
    let r = npyz::NpyFile::new(&bytes[..]).unwrap();
    let want: Vec<f32> = r.into_vec().unwrap();
    let spec = LnesSpec {
        sensor,
        ..LnesSpec::eventego3d()
    };
    let wins = windows(events, &spec, Stride::Window).unwrap();
    assert_eq!(wins.len() * spec.len(), want.len(), "window count");
    let mut frame = vec![0.0; spec.len()];
    let mut worst: f32 = 0.0;
    for (k, (_, range)) in wins.iter().enumerate() {
        lnes_frame(&events[range.clone()], &spec, &mut frame);
        for (a, b) in frame
            .iter()
            .zip(&want[k * spec.len()..(k + 1) * spec.len()])
        {
            worst = worst.max((a - b).abs());
        }
    }
    (wins.len(), worst)
}

#[test]
fn lnes_matches_an_independent_implementation_of_the_formula() {
    let Some(py) = common::python_with(&["numpy"]) else {
        eprintln!(
            "\n*** SKIPPED: python3 with numpy not found; the LNES cross-check needs it ***\n"
        );
        return;
    };
    // Synthetic: a dense random stream with out-of-sensor events and repeated pixels.
    let mut rng = 12345u64;
    let mut next = || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    let mut t = 0i64;
    let events: Vec<Event> = (0..20_000)
        .map(|_| {
            t += (next() % 100) as i64;
            Event {
                t_us: t,
                x: (next() % 650) as i16 - 5,
                y: (next() % 40) as i16 + 200,
                on: next() % 2 == 0,
            }
        })
        .collect();
    let (n, worst) = lnes_against_reference(&events, (640, 480), &py);
    eprintln!("LNES synthetic: {n} windows, worst difference {worst:.2e}");
    assert!(n >= 10 && worst <= 1e-6, "{worst}");
    // The real DVXplorer recording (320x240).
    if let Some(dir) = common::shared_data("events") {
        let mut r = Aedat4Reader::open(&dir.join("dvxplorer_sample.aedat4")).unwrap();
        let mut ev = Vec::new();
        while r.next_packet(&mut ev).unwrap() {}
        let (n, worst) = lnes_against_reference(&ev, (320, 240), &py);
        eprintln!("LNES DVXplorer: {n} windows, worst difference {worst:.2e}");
        assert!(n >= 17 && worst <= 1e-6, "{worst}");
    }
}
