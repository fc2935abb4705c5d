//! `hmdkit run --live`: a WebSocket client speaking the Foxglove protocol (subprotocol
//! `foxglove.sdk.v1`) sees hmdkit's channels advertised, subscribes, and receives each pose as
//! `run` writes it: the JSON pose equal to the pose file's line, the skeleton as a decodable
//! `foxglove.SceneUpdate`.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

use foxglove::Decode as _;
use hmdkit::events::Event;
use tungstenite::Message;
use tungstenite::client::IntoClientRequest;

use crate::common;

#[test]
fn live_view_serves_poses_to_a_foxglove_websocket_client() {
    let dir = common::tmp();
    // Two seconds of events, 10,000 per 33 ms window, replayed in real time.
    let events: Vec<Event> = (0..600_000i64)
        .map(|i| Event {
            t_us: i * 33_000 / 10_000,
            x: ((i * 7919) % 640) as i16,
            y: ((i * 104_729) % 480) as i16,
            on: i % 3 == 0,
        })
        .collect();
    let rec = dir.path().join("rec.aedat4");
    common::write_events(&rec, &events, (640, 480));
    let poses = dir.path().join("poses.jsonl");
    let model = common::root().join("fixtures/model/eventego3d_random.onnx");
    let mut child = Command::new(env!("CARGO_BIN_EXE_hmdkit"))
        .args(["run", "--model", model.to_str().unwrap(), "--events"])
        .arg(&rec)
        .arg("--out")
        .arg(&poses)
        .args(["--live", "127.0.0.1:0", "--realtime", "--threads", "1"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = BufReader::new(child.stderr.take().unwrap());
    let url = loop {
        let mut line = String::new();
        assert!(stderr.read_line(&mut line).unwrap() > 0, "run ended first");
        if let Some(rest) = line.strip_prefix("live view: ") {
            break rest.split_whitespace().next().unwrap().to_string();
        }
    };
    // The rest of stderr drains on its own thread, so that run never blocks on it.
    let drain = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap());

    let mut request = url.as_str().into_client_request().unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, _) = tungstenite::connect(request).expect("connect to the live view");
    // The server announces itself and its channels.
    let mut channels = std::collections::HashMap::new();
    while !(channels.contains_key("/hmdkit/pose") && channels.contains_key("/pose/skeleton")) {
        if let Message::Text(t) = ws.read().unwrap() {
            let v: serde_json::Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "advertise" {
                for c in v["channels"].as_array().unwrap() {
                    channels.insert(c["topic"].as_str().unwrap().to_string(), c.clone());
                }
            }
        }
    }
    assert_eq!(
        channels["/pose/skeleton"]["schemaName"],
        "foxglove.SceneUpdate"
    );
    assert_eq!(channels["/pose/skeleton"]["encoding"], "protobuf");
    assert_eq!(channels["/pose/lnes"]["schemaName"], "foxglove.RawImage");
    assert_eq!(channels["/hmdkit/pose"]["encoding"], "json");
    let subscribe = serde_json::json!({"op": "subscribe", "subscriptions": [
        {"id": 1, "channelId": channels["/hmdkit/pose"]["id"]},
        {"id": 2, "channelId": channels["/pose/skeleton"]["id"]},
        {"id": 3, "channelId": channels["/hmdkit/stats"]["id"]},
    ]});
    ws.send(Message::Text(subscribe.to_string().into()))
        .unwrap();

    // Message data: opcode 1, subscription id (u32), log time (u64, ns), payload.
    let (mut got_poses, mut got_scenes, mut got_stats) = (Vec::new(), 0, Vec::new());
    while got_poses.len() < 10 || got_scenes < 10 || got_stats.is_empty() {
        let Ok(msg) = ws.read() else { break };
        let Message::Binary(b) = msg else { continue };
        assert_eq!(b[0], 1, "message data");
        let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
        let payload = &b[13..];
        match sub {
            1 => got_poses.push(serde_json::from_slice::<serde_json::Value>(payload).unwrap()),
            2 => {
                let scene = foxglove::messages::SceneUpdate::decode(payload).unwrap();
                let entity = &scene.entities[0];
                assert_eq!(entity.frame_id, "event_camera");
                assert_eq!(entity.spheres.len(), 16);
                assert_eq!(entity.lines[0].points.len(), 2 * 15, "15 bones");
                got_scenes += 1;
            }
            3 => got_stats.push(serde_json::from_slice::<serde_json::Value>(payload).unwrap()),
            other => panic!("subscription {other}"),
        }
    }
    drop(ws);
    let status = child.wait().unwrap();
    let err = drain.join().unwrap();
    assert!(status.success(), "{err}");
    assert!(
        got_poses.len() >= 10 && got_scenes >= 10,
        "{} poses, {got_scenes} scenes",
        got_poses.len()
    );
    // Once a second: rate, latency, poses so far and windows dropped so far.
    let st = got_stats.first().expect("a stats message after a second");
    assert!(st["poses_per_s"].as_f64().unwrap() > 0.0, "{st}");
    assert!(st["latency_ms"].as_f64().unwrap() >= 0.0, "{st}");
    assert!(st["poses"].as_u64().unwrap() >= 1, "{st}");
    assert!(st["dropped_windows"].as_u64().is_some(), "{st}");
    // Each pose received live is the pose file's line of the same window.
    let file: Vec<serde_json::Value> = std::fs::read_to_string(&poses)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    for p in &got_poses {
        let line = file
            .iter()
            .find(|l| l["t_us"] == p["t_us"])
            .unwrap_or_else(|| panic!("no line for {}", p["t_us"]));
        assert_eq!(line["j3d"], p["j3d"]);
        assert_eq!(p["j3d"].as_array().unwrap().len(), 16);
    }
}
