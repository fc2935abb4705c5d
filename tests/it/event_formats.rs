//! Event inputs besides AEDAT 4: ROS 2 MCAP bags (event_camera_msgs/EventPacket in its four
//! encodings, dvs_msgs/EventArray) and Prophesee EVT 3.0 `.raw` files. Bags come from an
//! independent writer (mcap-ros2-support, tools/ros2_events_write.py; SKIPPED without it) and
//! from CDR built here byte by byte from the ROS 2 message definitions.

use crate::common;

use crate::common::*;
use hmdkit::events::{Event, EventSource};
use proptest::prelude::*;

fn read_all(path: &std::path::Path) -> (Vec<Event>, Box<dyn EventSource>) {
    let mut src = hmdkit::events::open(path).unwrap();
    let mut out = Vec::new();
    while src.next_batch(&mut out).unwrap() {}
    (out, src)
}

fn read_records(path: &std::path::Path) -> Vec<Event> {
    let b = std::fs::read(path).unwrap();
    b.chunks_exact(13)
        .map(|r| Event {
            t_us: i64::from_le_bytes(r[0..8].try_into().unwrap()),
            x: i16::from_le_bytes(r[8..10].try_into().unwrap()),
            y: i16::from_le_bytes(r[10..12].try_into().unwrap()),
            on: r[12] == 1,
        })
        .collect()
}

#[test]
fn bags_from_mcap_ros2_support_decode_exactly() {
    let Some(py) = python_with(&["mcap_ros2", "numpy"]) else {
        return;
    };
    let dir = tmp();
    let ok = std::process::Command::new(&py)
        .arg(root().join("tools/ros2_events_write.py"))
        .arg(dir.path())
        .status()
        .unwrap()
        .success();
    assert!(ok);
    let want = read_records(&dir.path().join("expected.bin"));
    assert_eq!(want.len(), 6000);
    for enc in ["mono", "libcaer", "libcaer_cmp", "dvs"] {
        let (got, src) = read_all(&dir.path().join(format!("{enc}.mcap")));
        assert_eq!(src.sensor_size(), Some((640, 480)), "{enc}");
        assert!(src.stopped().is_none(), "{enc}: {:?}", src.stopped());
        assert_eq!(got.len(), want.len(), "{enc}");
        assert!(got == want, "{enc}: decoded events differ");
    }
    let want3 = read_records(&dir.path().join("expected_evt3.bin"));
    let (got, _) = read_all(&dir.path().join("evt3.mcap"));
    assert!(got == want3, "evt3: decoded events differ");
}

/// Little-endian CDR built from the message definitions (alignment from after the 4-byte
/// encapsulation header).
#[derive(Default)]
struct CdrOut(Vec<u8>);

impl CdrOut {
    fn pad(&mut self, n: usize) {
        while !self.0.len().is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u16(&mut self, v: u16) {
        self.pad(2);
        self.0.extend(v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.pad(4);
        self.0.extend(v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.pad(8);
        self.0.extend(v.to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.0.extend(s.as_bytes());
        self.0.push(0);
    }
    fn header(&mut self, sec: u32, nsec: u32, frame: &str) {
        self.u32(sec);
        self.u32(nsec);
        self.string(frame);
    }
    fn done(self) -> Vec<u8> {
        let mut m = vec![0, 1, 0, 0];
        m.extend(self.0);
        m
    }
}

fn packet(encoding: &str, time_base: u64, payload: &[u8], w: u32, h: u32) -> Vec<u8> {
    let mut c = CdrOut::default();
    c.header(1, 2, "cam");
    c.u32(h);
    c.u32(w);
    c.u64(7);
    c.u64(time_base);
    c.string(encoding);
    c.0.push(0);
    c.u32(payload.len() as u32);
    c.0.extend(payload);
    c.done()
}

fn write_bag(path: &std::path::Path, schema: &str, messages: &[Vec<u8>], chunk: Option<u64>) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .chunk_size(chunk)
        .create(f)
        .unwrap();
    let sid = w.add_schema(schema, "ros2msg", b"(definition)").unwrap();
    let cid = w
        .add_channel(sid, "/events", "cdr", &Default::default())
        .unwrap();
    for (i, m) in messages.iter().enumerate() {
        let h = mcap::records::MessageHeader {
            channel_id: cid,
            sequence: i as u32,
            log_time: i as u64,
            publish_time: i as u64,
        };
        w.write_to_known_channel(&h, m).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn spec_built_bags_decode_exactly() {
    let dir = tmp();
    let ev = |t_us, x, y, on| Event { t_us, x, y, on };
    // mono: one 64-bit word per event, dt in ns after time_base.
    let base = 5_000_000_000u64; // 5 s in ns
    let mono_words = [(false, 10u64, 20u64, 1_000u64), (true, 639, 479, 2_500_000)];
    let mut payload = Vec::new();
    for (p, x, y, dt) in mono_words {
        payload.extend(((p as u64) << 63 | y << 48 | x << 32 | dt).to_le_bytes());
    }
    // An event outside the declared 640x480: dropped.
    payload.extend((700u64 << 32).to_le_bytes());
    let bag = dir.path().join("mono.mcap");
    write_bag(
        &bag,
        "event_camera_msgs/msg/EventPacket",
        &[packet("mono", base, &payload, 640, 480)],
        None,
    );
    let (got, _) = read_all(&bag);
    assert_eq!(
        got,
        vec![ev(5_000_001, 10, 20, false), ev(5_002_500, 639, 479, true)]
    );
    // libcaer_cmp: TIME_HIGH, TIME_LOW, ADDR_X, ADDR_Y (emits), VECT_BASE_Y + VECT_8.
    let w = |code: u16, v: u16| ((code << 12) | v).to_le_bytes();
    let mut cmp = Vec::new();
    for word in [
        w(0, 1),
        w(1, 3),
        w(2, 100),
        w(3, 0x0800 | 50),
        w(4, 200),
        w(5, 0b101),
    ] {
        cmp.extend(word);
    }
    let bag = dir.path().join("cmp.mcap");
    write_bag(
        &bag,
        "event_camera_msgs/msg/EventPacket",
        &[packet("libcaer_cmp", 2_000_000, &cmp, 640, 480)],
        None,
    );
    let (got, src) = read_all(&bag);
    let t = 2_000 + 4096 + 3;
    assert_eq!(
        got,
        vec![
            ev(t, 100, 50, true),
            ev(t, 100, 200, false),
            ev(t, 100, 202, false)
        ]
    );
    assert_eq!(src.sensor_size(), Some((640, 480)));
    // libcaer: {u32 data, i32 ts_us}, with the 2^31 us rollover inside a packet.
    let mut lc = Vec::new();
    for (x, y, p, ts) in [(3u32, 4u32, 1u32, 0x7fff_fff0u32), (5, 6, 0, 0x10)] {
        lc.extend((x << 17 | y << 2 | p << 1).to_le_bytes());
        lc.extend(ts.to_le_bytes());
    }
    let bag = dir.path().join("libcaer.mcap");
    write_bag(
        &bag,
        "event_camera_msgs/msg/EventPacket",
        &[packet("libcaer", 0, &lc, 640, 480)],
        None,
    );
    let (got, _) = read_all(&bag);
    assert_eq!(
        got,
        vec![
            ev(0x7fff_fff0, 3, 4, true),
            ev((1i64 << 31) + 0x10, 5, 6, false)
        ]
    );
    // dvs_msgs/EventArray: per-event structs, u16 x/y aligned to 2, the stamp to 4.
    let mut c = CdrOut::default();
    c.header(0, 0, "dvs");
    c.u32(480);
    c.u32(640);
    c.u32(2);
    for (x, y, sec, nsec, p) in [(1u16, 2u16, 10u32, 500_000u32, 1u8), (3, 4, 11, 0, 0)] {
        c.u16(x);
        c.u16(y);
        c.u32(sec);
        c.u32(nsec);
        c.0.push(p);
    }
    let bag = dir.path().join("dvs.mcap");
    write_bag(&bag, "dvs_msgs/msg/EventArray", &[c.done()], None);
    let (got, _) = read_all(&bag);
    assert_eq!(
        got,
        vec![ev(10_000_500, 1, 2, true), ev(11_000_000, 3, 4, false)]
    );
    // An unknown encoding stops with a message naming it.
    let bag = dir.path().join("bad.mcap");
    write_bag(
        &bag,
        "event_camera_msgs/msg/EventPacket",
        &[packet("evt4", 0, &[], 640, 480)],
        None,
    );
    let (_, src) = read_all(&bag);
    assert!(
        src.stopped().unwrap().contains("evt4"),
        "{:?}",
        src.stopped()
    );
    // A bag with no event topic is refused.
    let bag = dir.path().join("none.mcap");
    write_bag(
        &bag,
        "std_msgs/msg/String",
        &[vec![0, 1, 0, 0, 1, 0, 0, 0, 0]],
        None,
    );
    let e = format!("{:#}", hmdkit::events::open(&bag).err().unwrap());
    assert!(e.contains("none.mcap") && e.contains("EventPacket"), "{e}");
}

#[test]
fn truncated_bag_keeps_the_complete_chunks() {
    let dir = tmp();
    let msgs: Vec<Vec<u8>> = (0..200u64)
        .map(|k| {
            let words: Vec<u8> = (0..50u64)
                .flat_map(|i| ((i % 640) << 32 | (k * 1000 + i)).to_le_bytes())
                .collect();
            packet("mono", k * 1_000_000, &words, 640, 480)
        })
        .collect();
    let bag = dir.path().join("full.mcap");
    write_bag(&bag, "event_camera_msgs/msg/EventPacket", &msgs, Some(4096));
    let bytes = std::fs::read(&bag).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let (got, src) = read_all(&cut);
    assert!(src.stopped().is_some());
    assert!(got.len() > 1000 && got.len() < 10_000, "{}", got.len());
    assert_eq!(got.len() % 50, 0, "whole messages only");
    let (_, err) = hmdkit_ok_both(dir.path(), &["events", "info", "cut.mcap"]);
    assert!(err.contains("cut.mcap: decoding stopped early"), "{err}");
}

#[test]
fn raw_evt3_file_through_events_info() {
    let dir = tmp();
    let w = |kind: u16, v: u16| ((kind << 12) | v).to_le_bytes();
    let mut f = b"% date 2026-12-13\n% format EVT3;height=480;width=640\n% end\n".to_vec();
    for k in 0..100u16 {
        f.extend(w(0x8, k / 10));
        f.extend(w(0x6, (k % 10) * 400));
        f.extend(w(0x0, k));
        f.extend(w(0x2, (0x0800 * (k % 2)) | k));
    }
    std::fs::write(dir.path().join("rec.raw"), &f).unwrap();
    let out = hmdkit_ok_in(dir.path(), &["events", "info", "rec.raw", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["events"], 100);
    assert_eq!(v["on"], 50);
    assert_eq!(v["sensor"], serde_json::json!([640, 480]));
    assert_eq!(v["last"][0], 9 * 4096 + 9 * 400);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// Random payloads in every encoding and random bytes as EVT 3.0: no panic.
    #[test]
    fn fuzzed_event_payloads_never_panic(
        payload in proptest::collection::vec(any::<u8>(), 0..400),
        enc in prop_oneof![Just("mono"), Just("libcaer"), Just("libcaer_cmp"), Just("evt3")],
        cut in 0usize..64,
    ) {
        let dir = tmp();
        let mut msg = packet(enc, 123, &payload, 640, 480);
        let n = msg.len();
        msg.truncate(n - cut.min(n - 1));
        let bag = dir.path().join("f.mcap");
        write_bag(&bag, "event_camera_msgs/msg/EventPacket", &[msg.clone()], None);
        if let Ok(mut src) = hmdkit::events::open(&bag) {
            let mut out = Vec::new();
            while let Ok(true) = src.next_batch(&mut out) {}
        }
        write_bag(&bag, "dvs_msgs/msg/EventArray", &[msg], None);
        if let Ok(mut src) = hmdkit::events::open(&bag) {
            let mut out = Vec::new();
            while let Ok(true) = src.next_batch(&mut out) {}
        }
        let raw = dir.path().join("f.raw");
        std::fs::write(&raw, &payload).unwrap();
        if let Ok(mut src) = hmdkit::events::open(&raw) {
            let mut out = Vec::new();
            while let Ok(true) = src.next_batch(&mut out) {}
        }
    }
}

/// events.h5 written by h5py (float64 with 6 columns, int64 with 4, as the authors' loaders
/// accept both) decodes exactly, with the sensor size from event_meta.json.
#[test]
fn events_h5_from_h5py_decodes_exactly() {
    let Some(py) = python_with(&["h5py", "numpy"]) else {
        return;
    };
    let dir = tmp();
    let script = r#"
import sys, json, h5py, numpy as np
d = sys.argv[1]
rng = np.random.default_rng(2)
n = 200_000
t = 1_700_000_000_000_000 + np.cumsum(rng.integers(0, 5, n))
x = rng.integers(0, 640, n); y = rng.integers(0, 480, n); p = rng.integers(0, 2, n)
f = np.repeat(np.arange(n // 1000), 1000)
with h5py.File(d + '/a.h5', 'w') as h:
    h.create_dataset('event', data=np.stack([x, y, t, p, f, p * 3], 1).astype(np.float64), chunks=(4096, 6))
with h5py.File(d + '/b.h5', 'w') as h:
    h.create_dataset('event', data=np.stack([x, y, t, p], 1).astype(np.int64))
json.dump({'height': 480, 'width': 640}, open(d + '/event_meta.json', 'w'))
rec = np.zeros(n, dtype=[('t', '<i8'), ('x', '<i2'), ('y', '<i2'), ('on', 'u1')])
rec['t'], rec['x'], rec['y'], rec['on'] = t, x, y, p
rec.tofile(d + '/want.bin')
"#;
    let ok = std::process::Command::new(&py)
        .args(["-c", script])
        .arg(dir.path())
        .status()
        .unwrap()
        .success();
    assert!(ok);
    let want = read_records(&dir.path().join("want.bin"));
    for f in ["a.h5", "b.h5"] {
        let (got, src) = read_all(&dir.path().join(f));
        assert_eq!(src.sensor_size(), Some((640, 480)), "{f}");
        assert_eq!(got.len(), want.len(), "{f}");
        assert!(got == want, "{f}: decoded events differ");
    }
    // Not the layout: a clear message.
    let bad = dir.path().join("bad.h5");
    std::fs::write(&bad, b"not hdf5").unwrap();
    let e = format!("{:#}", hmdkit::events::open(&bad).err().unwrap());
    assert!(e.contains("bad.h5"), "{e}");
}

/// A live DV stream recorded with `events convert tcp://...`, and `events info -` on stdin.
#[test]
fn live_stream_recorded_by_convert_and_stdin_info() {
    use std::io::Write;
    let dir = tmp();
    let events: Vec<Event> = (0..20_000i64)
        .map(|i| Event {
            t_us: 1_000_000 + i * 3,
            x: (i % 640) as i16,
            y: ((i / 7) % 480) as i16,
            on: i % 5 < 2,
        })
        .collect();
    let file = hmdkit::events::aedat4::write_aedat4(
        &events,
        (640, 480),
        hmdkit::events::aedat4::Compression::Lz4,
        1000,
    )
    .unwrap();
    // DV's network stream: the file without its magic line.
    let stream = file[hmdkit::events::aedat4::MAGIC.len()..].to_vec();
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let server = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        s.write_all(&stream).unwrap();
    });
    let addr = format!("tcp://127.0.0.1:{port}");
    hmdkit_ok_both(dir.path(), &["events", "convert", &addr, "rec.aedat4"]);
    server.join().unwrap();
    let (got, _) = read_all(&dir.path().join("rec.aedat4"));
    assert!(got == events, "{} events recorded", got.len());
    // stdin.
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_hmdkit"))
        .args(["events", "info", "-", "--json"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(&file).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["events"], 20_000);
    assert_eq!(v["on"], 8_000);
}

/// A small events.h5 of `rows` x 5 int64 rows, contiguous or in deflated chunks of 64 rows.
fn small_events_h5(path: &std::path::Path, rows: usize, chunked: bool) {
    use hdf5_metno as hdf5;
    let data: Vec<i64> = (0..rows as i64)
        .flat_map(|i| [i % 640, i % 480, 1000 + 7 * i, i % 2, i / 50])
        .collect();
    let file = hdf5::File::create(path).unwrap();
    let b = file.new_dataset::<i64>();
    let b = if chunked {
        b.chunk((64, 5)).deflate(4)
    } else {
        b
    };
    let ds = b.shape((rows, 5)).create("event").unwrap();
    ds.write(ndarray::ArrayView2::from_shape((rows, 5), &data).unwrap())
        .unwrap();
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    /// events.h5 with bytes flipped or cut off: an error or fewer events, never a panic (the
    /// file is parsed by libhdf5; hmdkit checks the dataset's layout and every read).
    #[test]
    fn fuzzed_events_h5_never_panics(
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in prop::option::of(any::<prop::sample::Index>()),
        chunked in any::<bool>(),
    ) {
        let dir = tmp();
        let path = dir.path().join("events.h5");
        small_events_h5(&path, 300, chunked);
        let mut bytes = std::fs::read(&path).unwrap();
        for (at, v) in &flips {
            let i = at.index(bytes.len());
            bytes[i] ^= v | 1;
        }
        if let Some(c) = cut {
            bytes.truncate(c.index(bytes.len()));
        }
        std::fs::write(&path, &bytes).unwrap();
        if let Ok(mut src) = hmdkit::events::open(&path) {
            let mut out = Vec::new();
            while let Ok(true) = src.next_batch(&mut out) {
                // A corrupted size can claim many rows: a few blocks are enough here.
                if out.len() > 1 << 20 {
                    break;
                }
            }
        }
    }
}

/// The writer's layout read back, as a control for the fuzzing above.
#[test]
fn small_events_h5_reads_back() {
    let dir = tmp();
    for chunked in [false, true] {
        let path = dir.path().join("events.h5");
        small_events_h5(&path, 300, chunked);
        let (got, _) = read_all(&path);
        assert_eq!(got.len(), 300);
        assert_eq!(
            (got[299].t_us, got[299].x, got[299].y, got[299].on),
            (1000 + 7 * 299, 299, 299, true)
        );
    }
}

/// Bytes flipped, fields overwritten with extreme values, truncated and spliced: 120 mutants
/// of each of a real DVXplorer AEDAT 4 file (../shared; SKIPPED without it), an uncompressed
/// AEDAT 4 file, a chunked ROS 2 bag, an EVT 3.0 file and an events.h5 (hmdkit's writer),
/// each through [`common::whole_event_commands`].
#[test]
fn mutated_recordings_through_whole_commands_never_panic() {
    use rand::{Rng, SeedableRng};
    let dir = tmp();
    let mut originals: Vec<(String, Vec<u8>)> = Vec::new();
    if let Some(p) = shared_data("events/dvxplorer_sample.aedat4") {
        originals.push(("aedat4".into(), std::fs::read(p).unwrap()));
    }
    let events: Vec<Event> = (0..3000i64)
        .map(|i| Event {
            t_us: 1_000 + 37 * i,
            x: (i % 640) as i16,
            y: (i % 480) as i16,
            on: i % 3 == 0,
        })
        .collect();
    let mono: Vec<Vec<u8>> = events
        .chunks(500)
        .map(|c| {
            let payload: Vec<u8> = c
                .iter()
                .flat_map(|e| {
                    // mono: polarity, y, x, dt in ns after the packet's time base.
                    let dt_ns = (e.t_us as u64 - 1000) * 1000;
                    let word = (dt_ns & 0xffff_ffff)
                        | ((e.x as u64) << 32)
                        | ((e.y as u64) << 48)
                        | ((e.on as u64) << 63);
                    word.to_le_bytes()
                })
                .collect();
            packet("mono", 1_000_000, &payload, 640, 480) // time base 1 ms in ns
        })
        .collect();
    let bag = dir.path().join("orig.mcap");
    write_bag(&bag, "event_camera_msgs/msg/EventPacket", &mono, Some(4096));
    originals.push(("mcap".into(), std::fs::read(&bag).unwrap()));
    let aedat = dir.path().join("orig.aedat4");
    std::fs::write(
        &aedat,
        hmdkit::events::aedat4::write_aedat4(
            &events,
            (640, 480),
            hmdkit::events::aedat4::Compression::Lz4,
            256,
        )
        .unwrap(),
    )
    .unwrap();
    // Uncompressed packets too, so that mutations reach the events' own fields.
    originals.push((
        "aedat4".into(),
        hmdkit::events::aedat4::write_aedat4(
            &events,
            (640, 480),
            hmdkit::events::aedat4::Compression::None,
            256,
        )
        .unwrap(),
    ));
    let h5 = dir.path().join("orig.h5");
    hmdkit::events::convert::convert(&aedat, &h5, (640, 480), None).unwrap();
    originals.push(("h5".into(), std::fs::read(&h5).unwrap()));
    let w = |kind: u16, v: u16| ((kind << 12) | v).to_le_bytes();
    let mut raw = b"% format EVT3;height=480;width=640\n% end\n".to_vec();
    for k in 0..2000u16 {
        raw.extend(w(0x8, k / 100));
        raw.extend(w(0x6, (k % 100) * 40));
        raw.extend(w(0x0, k % 480));
        raw.extend(w(0x2, (0x0800 * (k % 2)) | (k % 640)));
    }
    originals.push(("raw".into(), raw));
    let mut model =
        hmdkit::infer::tract::TractModel::load(&root().join("fixtures/model/stateless_tiny.onnx"))
            .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(19);
    for (ext, original) in &originals {
        let mut panics = Vec::new();
        for case in 0..120 {
            let mut b = original.clone();
            match case % 5 {
                0 => {
                    for _ in 0..rng.random_range(1..16) {
                        let i = rng.random_range(0..b.len());
                        b[i] ^= 1 << rng.random_range(0..8);
                    }
                }
                1 => {
                    // An 8-byte field (a size, a timestamp) overwritten with an extreme value,
                    // at an 8-byte boundary half the time (where int64 columns lie).
                    let mut i = rng.random_range(0..b.len().saturating_sub(8));
                    if rng.random_bool(0.5) {
                        i -= i % 8;
                    }
                    let v: u64 =
                        [u64::MAX, 1 << 62, i64::MIN as u64, 0x7fff_ffff][rng.random_range(0..4)];
                    b[i..i + 8].copy_from_slice(&v.to_le_bytes());
                }
                2 => b.truncate(rng.random_range(0..b.len())),
                3 => {
                    // A span of the file copied over another place.
                    let n = rng.random_range(1..4096.min(b.len() / 2));
                    let from = rng.random_range(0..b.len() - n);
                    let to = rng.random_range(0..b.len() - n);
                    let span = b[from..from + n].to_vec();
                    b[to..to + n].copy_from_slice(&span);
                }
                _ => {
                    let i = rng.random_range(0..b.len());
                    let n = rng.random_range(1..64.min(b.len() - i + 1));
                    b.drain(i..i + n);
                }
            }
            let path = dir.path().join(format!("m.{ext}"));
            std::fs::write(&path, &b).unwrap();
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                common::whole_event_commands(&path, &mut model)
            }));
            if r.is_err() {
                let keep = dir.path().join(format!("panic_{case}.{ext}"));
                std::fs::copy(&path, &keep).unwrap();
                panics.push(case);
            }
        }
        assert!(panics.is_empty(), "{ext}: panics in cases {panics:?}");
    }
}

/// Two recordings of different sensors converted into one folder keep their own sizes
/// (`NAME.event_meta.json`); an `events.h5` gets the authors' `event_meta.json`; an `.h5`
/// with no size beside it is converted with a note naming the size taken.
#[test]
fn converted_h5_files_keep_their_own_sensor_size() {
    let dir = tmp();
    let rec = |name: &str, size: (u32, u32)| {
        let ev: Vec<Event> = (0..50)
            .map(|i| Event {
                t_us: 10 * i,
                x: (i % 100) as i16,
                y: 3,
                on: true,
            })
            .collect();
        write_events(&dir.path().join(name), &ev, size);
    };
    rec("a.aedat4", (320, 240));
    rec("b.aedat4", (640, 480));
    std::fs::create_dir(dir.path().join("out")).unwrap();
    hmdkit_ok_in(dir.path(), &["events", "convert", "a.aedat4", "out/a.h5"]);
    hmdkit_ok_in(dir.path(), &["events", "convert", "b.aedat4", "out/b.h5"]);
    hmdkit_ok_in(
        dir.path(),
        &["events", "convert", "b.aedat4", "out/events.h5"],
    );
    let sensor = |f: &str| -> serde_json::Value {
        let out = hmdkit_ok_in(dir.path(), &["events", "info", f, "--json"]);
        serde_json::from_str::<serde_json::Value>(&out).unwrap()["sensor"].clone()
    };
    assert_eq!(sensor("out/a.h5"), serde_json::json!([320, 240]));
    assert_eq!(sensor("out/b.h5"), serde_json::json!([640, 480]));
    assert!(dir.path().join("out/a.event_meta.json").is_file());
    assert!(dir.path().join("out/event_meta.json").is_file());
    std::fs::create_dir(dir.path().join("bare")).unwrap();
    std::fs::copy(dir.path().join("out/a.h5"), dir.path().join("bare/a.h5")).unwrap();
    assert_eq!(sensor("bare/a.h5"), serde_json::Value::Null);
    let (_, stderr) = hmdkit_ok_both(
        dir.path(),
        &["events", "convert", "bare/a.h5", "bare/a.aedat4"],
    );
    assert!(
        stderr.contains("declares no sensor size: events were kept inside 640x480"),
        "{stderr}"
    );
}

/// `kill -9` (a real signal) in the middle of `events convert`, while its input (stdin) is
/// still streaming: neither output format leaves a file under the output's name, and nothing
/// named like it.
#[test]
fn killed_convert_leaves_no_output() {
    use std::io::Write;
    let dir = tmp();
    let ev: Vec<Event> = (0..20_000i64)
        .map(|i| Event {
            t_us: i * 10,
            x: (i % 640) as i16,
            y: (i % 480) as i16,
            on: i % 2 == 0,
        })
        .collect();
    let rec = dir.path().join("in.aedat4");
    write_events(&rec, &ev, (640, 480));
    let bytes = std::fs::read(&rec).unwrap();
    for out in ["out.h5", "out.aedat4"] {
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_hmdkit"))
            .args(["events", "convert", "-", out])
            .current_dir(dir.path())
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let mut stdin = child.stdin.take().unwrap();
        // All but the end: the converter has written events and waits for more.
        stdin.write_all(&bytes[..bytes.len() - 100]).unwrap();
        stdin.flush().unwrap();
        std::thread::sleep(std::time::Duration::from_millis(500));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        drop(stdin);
        let left: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with("out") || n.contains("event_meta"))
            .collect();
        assert!(left.is_empty(), "{out}: left {left:?}");
    }
}
