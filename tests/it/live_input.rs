//! `hmdkit run` on live input: DV's network stream over TCP (also abused), stdin, poses that
//! leave as soon as they are computed, and the latency figures.

use crate::common::*;
use crate::infer::{fixture_model, run_args, sweep_recording, sweep_recording_from};

/// The sweep recording's bytes without the file's magic line: DV's network stream.
fn network_stream(file: &[u8]) -> Vec<u8> {
    file[hmdkit::events::aedat4::MAGIC.len()..].to_vec()
}

#[test]
fn live_tcp_stream_runs_and_ends_cleanly_or_reconnects() {
    use std::io::Write;
    let dir = tmp();
    // Three sessions of 4 windows (2400 events) each, 10 s apart on the camera's clock.
    let sessions: Vec<Vec<u8>> = (0..3)
        .map(|k| {
            let rec =
                sweep_recording_from(dir.path(), 4, 0, k * 10_000_000, &format!("s{k}.aedat4"));
            network_stream(&std::fs::read(&rec).unwrap())
        })
        .collect();
    // A server that sends one session per connection and closes it; then stops listening.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let server = std::thread::spawn(move || {
        for b in &sessions {
            let (mut s, _) = listener.accept().unwrap();
            s.write_all(b).unwrap();
        }
    });
    let addr = format!("tcp://127.0.0.1:{port}");
    let model = fixture_model();
    let (_, err) = hmdkit_ok_both(
        dir.path(),
        &run_args(model.to_str().unwrap(), &addr, "a.jsonl", &[]),
    );
    assert!(
        err.contains("recording ended early") && err.contains(&addr),
        "{err}"
    );
    let n = std::fs::read_to_string(dir.path().join("a.jsonl"))
        .unwrap()
        .lines()
        .count();
    assert!((1..=4).contains(&n), "{n} poses\n{err}");
    // Reconnecting: the next connections' streams are read too.
    let (_, err) = hmdkit_ok_both(
        dir.path(),
        &run_args(
            model.to_str().unwrap(),
            &addr,
            "b.jsonl",
            &["--reconnect-s", "1"],
        ),
    );
    // Both remaining sessions were read (windows may be dropped when the model is behind, so
    // count events), and the 10 s pause reset the state.
    assert!(err.contains("4800 events"), "{err}");
    assert!(err.contains("1 state resets"), "{err}");
    assert!(err.contains("no reconnection within 1 s"), "{err}");
    server.join().unwrap();
    // Nothing listening: a clear error.
    let e = hmdkit_fails_in(
        dir.path(),
        &run_args(model.to_str().unwrap(), &addr, "c.jsonl", &[]),
    );
    assert!(e.contains("cannot connect"), "{e}");
}

#[test]
fn stdin_stream_in_both_formats() {
    use std::io::Write;
    let dir = tmp();
    let rec = sweep_recording(dir.path(), 3, 0);
    let file = std::fs::read(&rec).unwrap();
    for bytes in [file.clone(), network_stream(&file)] {
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_hmdkit"))
            .args(run_args(fixture_model().to_str().unwrap(), "-", "-", &[]))
            .current_dir(dir.path())
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        child.stdin.take().unwrap().write_all(&bytes).unwrap();
        let out = child.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let lines = String::from_utf8_lossy(&out.stdout).lines().count();
        assert!((1..=3).contains(&lines), "{lines}");
    }
}

/// `hmdkit ARGS` with `bytes` written to its stdin, which stays open: the child, its stdin
/// (drop it to end the stream) and its stdout's lines as they come.
fn hmdkit_on_open_stdin(
    dir: &std::path::Path,
    args: &[&str],
    bytes: &[u8],
) -> (
    std::process::Child,
    std::process::ChildStdin,
    std::sync::mpsc::Receiver<String>,
) {
    use std::io::{BufRead, Write};
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_hmdkit"))
        .args(args)
        .current_dir(dir)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    stdin.write_all(bytes).unwrap();
    stdin.flush().unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for l in std::io::BufReader::new(stdout).lines() {
            let _ = tx.send(l.unwrap());
        }
    });
    (child, stdin, rx)
}

/// Live input (stdin) runs in latency mode: a window's pose is written as soon as its step
/// ends, while the stream stays open and before the next window is complete. With `--mode
/// throughput` the same pose waits for the next window's step.
#[test]
fn live_poses_leave_before_the_next_window() {
    let dir = tmp();
    // Two windows; all but the tail of the file is sent, so window 1 is complete (an event
    // of window 2 has arrived) and window 2 is not.
    let rec = sweep_recording(dir.path(), 2, 0);
    let file = std::fs::read(&rec).unwrap();
    let model = fixture_model();
    let first_line_within = |extra: &[&str], secs: u64| -> Option<String> {
        let args = run_args(model.to_str().unwrap(), "-", "-", extra);
        let (child, stdin, rx) =
            hmdkit_on_open_stdin(dir.path(), &args, &file[..file.len() - 1500]);
        let line = rx.recv_timeout(std::time::Duration::from_secs(secs)).ok();
        drop(stdin);
        child.wait_with_output().unwrap();
        line
    };
    let line = first_line_within(&[], 20).expect("no pose while the stream stayed open");
    let v: serde_json::Value = serde_json::from_str(&line).unwrap();
    assert_eq!(v["t_us"], 33_000);
    assert!(
        first_line_within(&["--mode", "throughput"], 3).is_none(),
        "throughput mode is expected to hold the pose until the next window's step"
    );
}

/// At 140 poses/s (`--stride-ms 7`, overlapping windows) live input runs the model as two
/// pipelined halves in latency mode, and still writes the poses of the windows it ran while
/// the stream stays open (a pose leaves when its second half ends, not at the next window).
#[test]
fn live_poses_at_140_hz_leave_as_soon_as_computed() {
    let dir = tmp();
    let rec = sweep_recording(dir.path(), 6, 0);
    let file = std::fs::read(&rec).unwrap();
    // Every line written while the stream stays open (until none came for 4 s), and the
    // end-of-run figures once it is closed.
    let model = fixture_model();
    let lines_while_open = |extra: &[&str]| -> (usize, serde_json::Value) {
        let mut args = run_args(model.to_str().unwrap(), "-", "-", extra);
        args.extend(["--stride-ms", "7", "--json-stats"]);
        let (child, stdin, rx) =
            hmdkit_on_open_stdin(dir.path(), &args, &file[..file.len() - 1500]);
        let mut n = 0;
        while rx.recv_timeout(std::time::Duration::from_secs(4)).is_ok() {
            n += 1;
        }
        drop(stdin);
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        let stats = serde_json::from_str(stderr.lines().last().unwrap()).unwrap();
        (n, stats)
    };
    let (latency, stats) = lines_while_open(&[]);
    assert_eq!(stats["mode"], "latency", "{stats}");
    assert_eq!(stats["pipelined"], true, "{stats}");
    // Windows that find the queue full are dropped (the stream comes as one burst), so the
    // number that run varies; those that ran before the end came out while it was open.
    assert!(
        latency >= 2,
        "only {latency} poses while the stream was open, {} in all",
        stats["poses"]
    );
    let (_, stats) = lines_while_open(&["--mode", "throughput"]);
    assert_eq!(stats["pipelined"], true, "{stats}");
}

/// `--json-stats`: the end-of-run figures as one JSON object, with the loop's mode (latency
/// for `--realtime`, throughput offline), how the model ran, and the latency distribution.
#[test]
fn json_stats_give_the_mode_and_the_latency_distribution() {
    let dir = tmp();
    let rec = sweep_recording(dir.path(), 4, 0);
    for (extra, mode, pipelined) in [
        (&["--realtime"][..], "latency", false),
        (&["--realtime", "--stride-ms", "7"][..], "latency", true),
        (&[][..], "throughput", true),
    ] {
        let mut args = vec!["--json-stats"];
        args.extend_from_slice(extra);
        let (_, stderr) = hmdkit_ok_both(
            dir.path(),
            &run_args(
                fixture_model().to_str().unwrap(),
                rec.to_str().unwrap(),
                "p.jsonl",
                &args,
            ),
        );
        let v: serde_json::Value = serde_json::from_str(stderr.lines().last().unwrap()).unwrap();
        assert_eq!(v["mode"], mode, "{stderr}");
        assert_eq!(v["pipelined"], pipelined, "{stderr}");
        if !pipelined {
            assert_eq!(v["poses"], 4);
        }
        let l = &v["latency_ms"];
        let (p50, p99, max) = (
            l["p50"].as_f64().unwrap(),
            l["p99"].as_f64().unwrap(),
            l["max"].as_f64().unwrap(),
        );
        assert!(0.0 < p50 && p50 <= p99 && p99 <= max, "{l}");
        assert_eq!(v["events_dropped"]["corrupt_timestamp"], 0);
    }
}

/// Live input under abuse, on loopback: a sender of garbage, one that disconnects in the
/// middle of a packet, one that stalls, and one that floods far faster than real time. Each
/// run ends cleanly (no panic, exit status 0 or 1 with a message), the stalled stream is read
/// whole, the flood's dropped windows are counted, and memory stays bounded.
#[test]
fn live_tcp_input_under_abuse() {
    use std::io::Write;
    let dir = tmp();
    let session = network_stream(&std::fs::read(sweep_recording(dir.path(), 4, 0)).unwrap());
    let flood = network_stream(
        &std::fs::read(sweep_recording_from(dir.path(), 600, 0, 0, "flood.aedat4")).unwrap(),
    );
    let mut garbage = vec![0u8; 1 << 16];
    let mut s = 0x1234_5678u32;
    for b in garbage.iter_mut() {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        *b = s as u8;
    }
    // Each sender: what it writes, with pauses, before it closes.
    type Sender = Box<dyn FnOnce(&mut std::net::TcpStream) + Send>;
    let cases: Vec<(&str, Sender)> = vec![
        ("garbage", Box::new(move |c| drop(c.write_all(&garbage)))),
        ("mid-packet", {
            let b = session.clone();
            Box::new(move |c| drop(c.write_all(&b[..b.len() / 2 + 7])))
        }),
        ("stall", {
            let b = session.clone();
            Box::new(move |c| {
                let _ = c.write_all(&b[..b.len() / 3]);
                std::thread::sleep(std::time::Duration::from_millis(1500));
                let _ = c.write_all(&b[b.len() / 3..]);
            })
        }),
        ("flood", Box::new(move |c| drop(c.write_all(&flood)))),
    ];
    let model = fixture_model();
    for (name, send) in cases {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = format!("tcp://127.0.0.1:{}", listener.local_addr().unwrap().port());
        let server = std::thread::spawn(move || {
            let (mut c, _) = listener.accept().unwrap();
            send(&mut c);
        });
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_hmdkit"))
            .args(run_args(model.to_str().unwrap(), &addr, "p.jsonl", &[]))
            .current_dir(dir.path())
            .output()
            .unwrap();
        server.join().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            matches!(out.status.code(), Some(0 | 1)) && !err.contains("panicked"),
            "{name}: {:?}\n{err}",
            out.status
        );
        assert!(
            out.status.success() || err.contains(&addr),
            "{name}: the error names the stream\n{err}"
        );
        match name {
            "stall" => assert!(err.contains("2400 events"), "{name}: {err}"),
            "flood" => {
                let dropped: u64 = err
                    .split("windows: ")
                    .nth(1)
                    .and_then(|r| r.split_whitespace().next())
                    .and_then(|n| n.parse().ok())
                    .unwrap_or_else(|| panic!("no dropped count in {err}"));
                assert!(err.contains("360000 events") && dropped > 0, "{err}");
            }
            _ => {}
        }
    }
    // The children's peak resident memory (the largest of every child this test binary ran).
    let peak_kib = hmdkit_kernels::platform::children_peak_rss_kib().expect("getrusage");
    let peak_mb = peak_kib as f64 / 1024.0;
    eprintln!("peak RSS of hmdkit children: {peak_mb:.0} MB");
    assert!(peak_mb < 1024.0, "{peak_mb} MB");
}

/// `bench run`'s latency table runs every stride live from a loopback DV network stream too,
/// in the model `run` picks for live input (whole at 33 ms, the two halves at 7 ms).
#[test]
fn bench_latency_table_has_live_tcp_rows() {
    let dir = tmp();
    let model = fixture_model();
    let (out, _) = hmdkit_ok_both(
        dir.path(),
        &[
            "bench",
            "run",
            "--model",
            model.to_str().unwrap(),
            "--latency-only",
            "--realtime-s",
            "0.5",
        ],
    );
    let live: Vec<&str> = out.lines().filter(|l| l.contains("live TCP")).collect();
    assert_eq!(live.len(), 2, "{out}");
    assert!(live[0].contains("| whole | 33 ms |"), "{out}");
    assert!(live[1].contains("| two halves | 7 ms |"), "{out}");
}
