//! `hmdkit run --live`: each pose the moment it is written, served over the Foxglove WebSocket
//! protocol (the `foxglove` SDK's server) for the Foxglove app to show live. Topics:
//!
//! - `/pose/skeleton`: `foxglove.SceneUpdate` (protobuf) in the `event_camera` frame, a sphere
//!   per joint and the bones as a line list;
//! - `/pose/lnes`: `foxglove.RawImage` (protobuf, `rgb8`, ON red and OFF blue), the window's
//!   LNES frame; `/pose/joints2d`: `foxglove.ImageAnnotations` on it (with `--calib`);
//! - `/hmdkit/pose`: `{t_us, events, j3d}` as JSON, what the pose file holds, for scripts;
//! - `/hmdkit/stats`: `{poses_per_s, latency_ms, poses}` as JSON once a second, for a plot.
//!
//! Logging costs nothing while no client subscribes; a slow client cannot hold `run` back
//! (the SDK queues per client and drops).

use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context as _, Result};
use foxglove::messages::{
    Color, ImageAnnotations, LinePrimitive, Point2, Point3, PointsAnnotation, Pose, Quaternion,
    RawImage, SceneEntity, SceneUpdate, SpherePrimitive, Vector3,
};
use foxglove::{Channel, Context, RawChannel, Schema, WebSocketServerHandle};

/// The JSON Schema of `/hmdkit/pose`.
const POSE_SCHEMA: &str = r#"{"type":"object","properties":{"t_us":{"type":"integer"},"events":{"type":"integer"},"j3d":{"type":"array","items":{"type":"array","items":{"type":"number"}}}}}"#;
/// The JSON Schema of `/hmdkit/stats`.
const STATS_SCHEMA: &str = r#"{"type":"object","properties":{"poses_per_s":{"type":"number"},"latency_ms":{"type":"number"},"poses":{"type":"integer"}}}"#;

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
}

/// The live view's server and channels.
pub struct LiveView {
    server: WebSocketServerHandle,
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
            poses: 0,
            period: (Instant::now(), 0, Vec::new()),
            _context: context,
        })
    }

    /// The port the server listens on.
    pub fn port(&self) -> u16 {
        self.server.port()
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
        } = p;
        let t_ns = u64::try_from(t_us).unwrap_or(0).saturating_mul(1000);
        let stamp = Some(foxglove::messages::Timestamp::new(
            (t_ns / 1_000_000_000) as u32,
            (t_ns % 1_000_000_000) as u32,
        ));
        self.skeleton.log_with_time(&skeleton(stamp, j3d), t_ns);
        self.lnes
            .log_with_time(&lnes_image(stamp, lnes, fw, fh), t_ns);
        if let Some((j2d, (sw, sh))) = j2d {
            // Sensor pixels onto the LNES frame (the frame is the sensor resized).
            let (sx, sy) = (fw as f64 / sw.max(1) as f64, fh as f64 / sh.max(1) as f64);
            let points: Vec<Point2> = j2d
                .iter()
                .flatten()
                .map(|p| Point2 {
                    x: (p[0] + 0.5) * sx - 0.5,
                    y: (p[1] + 0.5) * sy - 0.5,
                })
                .collect();
            let annotation = PointsAnnotation {
                timestamp: stamp,
                r#type: foxglove::messages::points_annotation::Type::Points as i32,
                points,
                outline_color: Some(green()),
                thickness: 4.0,
                ..Default::default()
            };
            self.joints2d.log_with_time(
                &ImageAnnotations {
                    points: vec![annotation],
                    ..Default::default()
                },
                t_ns,
            );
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
            });
            self.stats.log_with_meta(
                stats.to_string().as_bytes(),
                foxglove::PartialMetadata::with_log_time(t_ns),
            );
            self.period = (Instant::now(), 0, Vec::new());
        }
    }
}

fn green() -> Color {
    Color {
        r: 0.1,
        g: 0.9,
        b: 0.2,
        a: 1.0,
    }
}

/// A sphere per joint and the bones as a line list, in the `event_camera` frame.
fn skeleton(stamp: Option<foxglove::messages::Timestamp>, j3d: &[[f64; 3]]) -> SceneUpdate {
    let at = |p: &[f64; 3]| Point3 {
        x: p[0],
        y: p[1],
        z: p[2],
    };
    let identity = || Pose {
        position: Some(Vector3::default()),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    };
    let spheres = j3d
        .iter()
        .map(|p| SpherePrimitive {
            pose: Some(Pose {
                position: Some(Vector3 {
                    x: p[0],
                    y: p[1],
                    z: p[2],
                }),
                ..identity()
            }),
            size: Some(Vector3 {
                x: 0.04,
                y: 0.04,
                z: 0.04,
            }),
            color: Some(green()),
        })
        .collect();
    let mut points = Vec::new();
    for (j, parent) in crate::body::skeleton::BONE_PARENTS.iter().enumerate() {
        if let (Some(p), Some(a)) = (parent, j3d.get(j))
            && let Some(b) = j3d.get(*p)
        {
            points.extend([at(a), at(b)]);
        }
    }
    SceneUpdate {
        entities: vec![SceneEntity {
            timestamp: stamp,
            frame_id: "event_camera".into(),
            id: "pose".into(),
            spheres,
            lines: vec![LinePrimitive {
                r#type: foxglove::messages::line_primitive::Type::LineList as i32,
                pose: Some(identity()),
                thickness: 0.01,
                points,
                color: Some(Color {
                    r: 0.8,
                    g: 0.8,
                    b: 0.8,
                    a: 1.0,
                }),
                ..Default::default()
            }],
            ..Default::default()
        }],
        ..Default::default()
    }
}

/// The LNES frame (`2 x h x w`, OFF then ON) as an `rgb8` image: ON red, OFF blue.
fn lnes_image(
    stamp: Option<foxglove::messages::Timestamp>,
    lnes: &[f32],
    w: u32,
    h: u32,
) -> RawImage {
    let n = (w * h) as usize;
    let mut rgb = vec![0u8; 3 * n];
    for i in 0..n.min(lnes.len() / 2) {
        rgb[3 * i] = (lnes[n + i].clamp(0.0, 1.0) * 255.0).round() as u8;
        rgb[3 * i + 2] = (lnes[i].clamp(0.0, 1.0) * 255.0).round() as u8;
    }
    RawImage {
        timestamp: stamp,
        frame_id: "event_camera".into(),
        width: w,
        height: h,
        encoding: "rgb8".into(),
        step: 3 * w,
        data: rgb.into(),
    }
}
