//! The Foxglove messages hmdkit sends, built once for the MCAP files ([`super::mcap`]) and the
//! live view ([`super::live`]): the foxglove SDK's own types, protobuf-encoded with the
//! schemas the SDK carries, images as raw bytes. Frames: `event_camera` is hmdkit's camera
//! frame (x right, y down, z forward), metres.

use foxglove::messages::{
    Color, FrameTransform, ImageAnnotations, LinePrimitive, Point2, Point3, PointsAnnotation, Pose,
    Quaternion, RawImage, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
};
use nalgebra::Isometry3;

/// `t_ns` (nanoseconds since the epoch, or since the recording's start) as a timestamp.
pub fn timestamp(t_ns: u64) -> Timestamp {
    Timestamp::new(
        u32::try_from(t_ns / 1_000_000_000).unwrap_or(u32::MAX),
        (t_ns % 1_000_000_000) as u32,
    )
}

/// Green for a valid joint, red for one occluded or outside the image.
pub fn joint_colour(ok: bool) -> Color {
    if ok {
        Color {
            r: 0.1,
            g: 0.9,
            b: 0.2,
            a: 1.0,
        }
    } else {
        Color {
            r: 0.9,
            g: 0.1,
            b: 0.1,
            a: 1.0,
        }
    }
}

fn identity() -> Pose {
    Pose {
        position: Some(Vector3::default()),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    }
}

/// One skeleton in the `event_camera` frame: a sphere per present joint (coloured by `ok`)
/// and the bones between present joints as a line list.
pub fn skeleton(t_ns: u64, id: &str, joints: &[Option<[f64; 3]>], ok: &[bool]) -> SceneUpdate {
    let spheres = joints
        .iter()
        .zip(ok.iter().chain(std::iter::repeat(&true)))
        .filter_map(|(j, ok)| {
            let j = (*j)?;
            Some(SpherePrimitive {
                pose: Some(Pose {
                    position: Some(Vector3 {
                        x: j[0],
                        y: j[1],
                        z: j[2],
                    }),
                    ..identity()
                }),
                size: Some(Vector3 {
                    x: 0.04,
                    y: 0.04,
                    z: 0.04,
                }),
                color: Some(joint_colour(*ok)),
            })
        })
        .collect();
    let at = |p: &[f64; 3]| Point3 {
        x: p[0],
        y: p[1],
        z: p[2],
    };
    let mut points = Vec::new();
    for (j, parent) in crate::body::skeleton::BONE_PARENTS.iter().enumerate() {
        if let (Some(p), Some(Some(a))) = (parent, joints.get(j))
            && let Some(Some(b)) = joints.get(*p)
        {
            points.extend([at(a), at(b)]);
        }
    }
    SceneUpdate {
        entities: vec![SceneEntity {
            timestamp: Some(timestamp(t_ns)),
            frame_id: "event_camera".into(),
            id: id.into(),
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

/// An image in the `event_camera` frame, rows packed: `encoding` `mono8` (one byte a pixel)
/// or `rgb8` (three).
pub fn raw_image(t_ns: u64, width: u32, height: u32, encoding: &str, data: Vec<u8>) -> RawImage {
    let step = data.len() as u32 / height.max(1);
    RawImage {
        timestamp: Some(timestamp(t_ns)),
        frame_id: "event_camera".into(),
        width,
        height,
        encoding: encoding.into(),
        step,
        data: data.into(),
    }
}

/// An LNES frame (`2 x h x w`, OFF then ON) as `rgb8`: ON red, OFF blue.
pub fn lnes_image(t_ns: u64, lnes: &[f32], w: u32, h: u32) -> RawImage {
    let n = (w * h) as usize;
    let mut rgb = vec![0u8; 3 * n];
    for i in 0..n.min(lnes.len() / 2) {
        rgb[3 * i] = (lnes[n + i].clamp(0.0, 1.0) * 255.0).round() as u8;
        rgb[3 * i + 2] = (lnes[i].clamp(0.0, 1.0) * 255.0).round() as u8;
    }
    raw_image(t_ns, w, h, "rgb8", rgb)
}

/// Points `(u, v)` (pixels of the image they annotate) drawn as green dots.
pub fn points_2d(t_ns: u64, points: impl IntoIterator<Item = [f64; 2]>) -> ImageAnnotations {
    ImageAnnotations {
        points: vec![PointsAnnotation {
            timestamp: Some(timestamp(t_ns)),
            r#type: foxglove::messages::points_annotation::Type::Points as i32,
            points: points
                .into_iter()
                .map(|p| Point2 { x: p[0], y: p[1] })
                .collect(),
            outline_color: Some(joint_colour(true)),
            fill_color: Some(joint_colour(true)),
            thickness: 4.0,
            ..Default::default()
        }],
        ..Default::default()
    }
}

/// The pose of `child` in `parent` (`T_parent_from_child`) at `t_ns`.
pub fn frame_transform(
    t_ns: u64,
    parent: &str,
    child: &str,
    t_parent_from_child: &Isometry3<f64>,
) -> FrameTransform {
    let p = t_parent_from_child.translation.vector;
    let q = t_parent_from_child.rotation.coords; // (i, j, k, w)
    FrameTransform {
        timestamp: Some(timestamp(t_ns)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 {
            x: p.x,
            y: p.y,
            z: p.z,
        }),
        rotation: Some(Quaternion {
            x: q[0],
            y: q[1],
            z: q[2],
            w: q[3],
        }),
    }
}
