//! `hmdkit run --live`: each pose the moment it is written, served over the Foxglove WebSocket
//! protocol (the `foxglove` SDK's server) for the Foxglove app to show live. Topics:
//!
//! - `/pose/skeleton`: `foxglove.SceneUpdate` (protobuf) in the `event_camera` frame, a sphere
//!   per joint and the bones as a line list;
//! - `/pose/lnes`: `foxglove.RawImage` (protobuf, `rgb8`, ON red and OFF blue), the window's
//!   LNES frame; `/pose/joints2d`: `foxglove.ImageAnnotations` on it (with `--calib`);
//! - `/hmdkit/pose`: `{t_us, events, j3d}` as JSON, what the pose file holds, for scripts;
//! - `/hmdkit/stats`: `{poses_per_s, latency_ms, poses, dropped_windows}` as JSON once a
//!   second, for a plot (`dropped_windows`: windows left out so far because inference was
//!   behind).
//!
//! Logging costs nothing while no client subscribes; a slow client cannot hold `run` back
//! (the SDK queues per client and drops).

use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context as _, Result};
use foxglove::messages::{ImageAnnotations, RawImage, SceneUpdate};
use foxglove::{Channel, Context, RawChannel, Schema, WebSocketServerHandle};

use super::messages;

/// The JSON Schema of `/hmdkit/pose`.
const POSE_SCHEMA: &str = r#"{"type":"object","properties":{"t_us":{"type":"integer"},"events":{"type":"integer"},"j3d":{"type":"array","items":{"type":"array","items":{"type":"number"}}}}}"#;
/// The JSON Schema of `/hmdkit/stats`.
const STATS_SCHEMA: &str = r#"{"type":"object","properties":{"poses_per_s":{"type":"number"},"latency_ms":{"type":"number"},"poses":{"type":"integer"},"dropped_windows":{"type":"integer"}}}"#;

/// A joint's pixel `(u, v)`, `None` where it does not project.
pub type Joint2d = Option<[f64; 2]>;

/// One pose for the live view.
pub struct LivePose<'a> {
    /// End of the window, microseconds.
    pub t_us: i64,
    /// Events in the window.
    pub events: usize,
    /// 16 joints, metres, camera frame.
    pub j3d: &'a [[f64; 3]],
    /// The 2D joints in sensor pixels, where a camera is known, and the sensor size.
    pub j2d: Option<(&'a [Joint2d], (u32, u32))>,
    /// The window's LNES frame, `2 x h x w`, and its size `(w, h)`.
    pub lnes: (&'a [f32], (u32, u32)),
    /// From the window being ready to now, milliseconds.
    pub latency_ms: f64,
    /// Windows dropped so far because inference was behind.
    pub dropped_windows: u64,
}

/// The live view's server and channels.
pub struct LiveView {
    server: WebSocketServerHandle,
    /// The host the server listens on, as given.
    host: String,
    skeleton: Channel<SceneUpdate>,
    lnes: Channel<RawImage>,
    joints2d: Channel<ImageAnnotations>,
    pose: Arc<RawChannel>,
    stats: Arc<RawChannel>,
    /// Poses so far, and the start and pose count of the current one-second period with its
    /// latencies (ms).
    poses: u64,
    period: (Instant, u64, Vec<f64>),
    _context: Arc<Context>,
}

impl LiveView {
    /// Serve on `addr` (`host:port`; port 0 picks a free one).
    pub fn start(addr: &str) -> Result<Self> {
        let (host, port) = addr
            .rsplit_once(':')
            .and_then(|(h, p)| Some((h.trim_matches(['[', ']']), p.parse::<u16>().ok()?)))
            .with_context(|| format!("--live {addr}: expected HOST:PORT, e.g. 127.0.0.1:8765"))?;
        let context = Context::new();
        let server = context
            .websocket_server()
            .name("hmdkit run")
            .bind(host, port)
            .start_blocking()
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("--live {addr}: cannot serve the live view"))?;
        let json = |topic: &str, name: &str, schema: &str| -> Result<Arc<RawChannel>> {
            context
                .channel_builder(topic)
                .message_encoding("json")
                .schema(Schema::new(name, "jsonschema", schema.as_bytes().to_vec()))
                .build_raw()
                .map_err(|e| anyhow::anyhow!("{topic}: {e}"))
        };
        Ok(Self {
            skeleton: context.channel_builder("/pose/skeleton").build(),
            lnes: context.channel_builder("/pose/lnes").build(),
            joints2d: context.channel_builder("/pose/joints2d").build(),
            pose: json("/hmdkit/pose", "hmdkit.Pose", POSE_SCHEMA)?,
            stats: json("/hmdkit/stats", "hmdkit.Stats", STATS_SCHEMA)?,
            server,
            host: host.to_string(),
            poses: 0,
            period: (Instant::now(), 0, Vec::new()),
            _context: context,
        })
    }

    /// The address clients connect to: `ws://HOST:PORT`, the port the server took.
    pub fn url(&self) -> String {
        format!("ws://{}:{}", self.host, self.server.port())
    }

    /// Send one pose to every subscribed client.
    pub fn pose(&mut self, p: LivePose<'_>) {
        let LivePose {
            t_us,
            events,
            j3d,
            j2d,
            lnes: (lnes, (fw, fh)),
            latency_ms,
            dropped_windows,
        } = p;
        let t_ns = u64::try_from(t_us).unwrap_or(0).saturating_mul(1000);
        let joints: Vec<Option<[f64; 3]>> = j3d.iter().map(|j| Some(*j)).collect();
        self.skeleton
            .log_with_time(&messages::skeleton(t_ns, "pose", &joints, &[]), t_ns);
        self.lnes
            .log_with_time(&messages::lnes_image(t_ns, lnes, fw, fh), t_ns);
        if let Some((j2d, (sw, sh))) = j2d {
            // Sensor pixels onto the LNES frame (the frame is the sensor resized).
            let (sx, sy) = (fw as f64 / sw.max(1) as f64, fh as f64 / sh.max(1) as f64);
            let points = j2d
                .iter()
                .flatten()
                .map(|p| [(p[0] + 0.5) * sx - 0.5, (p[1] + 0.5) * sy - 0.5]);
            self.joints2d
                .log_with_time(&messages::points_2d(t_ns, points), t_ns);
        }
        let line = serde_json::json!({"t_us": t_us, "events": events, "j3d": j3d});
        self.pose.log_with_meta(
            line.to_string().as_bytes(),
            foxglove::PartialMetadata::with_log_time(t_ns),
        );
        self.poses += 1;
        let (start, n, latencies) = &mut self.period;
        *n += 1;
        latencies.push(latency_ms);
        let dt = start.elapsed().as_secs_f64();
        if dt >= 1.0 {
            let stats = serde_json::json!({
                "poses_per_s": *n as f64 / dt,
                "latency_ms": crate::util::median(latencies),
                "poses": self.poses,
                "dropped_windows": dropped_windows,
            });
            self.stats.log_with_meta(
                stats.to_string().as_bytes(),
                foxglove::PartialMetadata::with_log_time(t_ns),
            );
            self.period = (Instant::now(), 0, Vec::new());
        }
    }
}
