//! `J = M_WE * G` per frame and the 2D joints through the fisheye model, with a flag for
//! joints the sensor does not image.

use nalgebra::{Isometry3, Point2, Point3};
use serde::Serialize;

use crate::camera::{CameraModel, off_axis_angle};

/// Where a camera-frame joint lands on the sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Imaged {
    /// Inside the sensor and inside the image circle.
    InImage,
    /// Projected, but outside the sensor's pixels.
    OutsideImage,
    /// Further off-axis than the image circle (the lens's half field of view).
    OutsideCircle,
    /// Not imaged by the model at all (behind a pinhole camera, or outside its domain).
    NotImaged,
    /// The joint is missing in the input.
    Missing,
}

/// One joint of one frame in the camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoJoint {
    /// Camera frame (x right, y down, z forward), metres; `None` when missing.
    pub p_camera: Option<Point3<f64>>,
    /// Pixel `(u, v)` when the model images it (also outside the sensor).
    pub pixel: Option<Point2<f64>>,
    /// Whether the joint is imaged and seen.
    pub imaged: Imaged,
}

/// Camera-frame joints and their pixels for one frame. `t_event_from_world` is `M_WE`;
/// `max_off_axis_deg` is the image circle (half the lens's field of view, 95 for the
/// EventEgo3D++ headset).
pub fn ego_joints(
    camera: &dyn CameraModel,
    t_event_from_world: &Isometry3<f64>,
    world: &[Option<Point3<f64>>],
    max_off_axis_deg: f64,
) -> Vec<EgoJoint> {
    world
        .iter()
        .map(|g| {
            let Some(g) = g else {
                return EgoJoint {
                    p_camera: None,
                    pixel: None,
                    imaged: Imaged::Missing,
                };
            };
            let p = t_event_from_world * g;
            let pixel = camera.project(&p.coords);
            let imaged = match pixel {
                None => Imaged::NotImaged,
                Some(_) if off_axis_angle(&p.coords).to_degrees() > max_off_axis_deg => {
                    Imaged::OutsideCircle
                }
                Some(px) if !camera.in_image(&px) => Imaged::OutsideImage,
                Some(_) => Imaged::InImage,
            };
            EgoJoint {
                p_camera: Some(p),
                pixel,
                imaged,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Camera;
    use crate::camera::formats::read_camera;
    use nalgebra::{Matrix4, Translation3, UnitQuaternion, Vector3, Vector4};
    use rand::{Rng, SeedableRng};

    fn headset() -> Camera {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("fixtures/cameras/eventego3d-intrinsics.json");
        read_camera(&p, None).unwrap().0
    }

    #[test]
    fn joints_are_exact_and_pixels_agree_with_the_model() {
        let cam = headset();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (mut worst_m, mut worst_px, mut worst_rad): (f64, f64, f64) = (0.0, 0.0, 0.0);
        let mut counts = std::collections::BTreeMap::new();
        for _ in 0..200 {
            let m_we = Isometry3::from_parts(
                Translation3::new(
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-2.0..2.0),
                ),
                UnitQuaternion::from_scaled_axis(Vector3::new(
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )),
            );
            let world: Vec<Option<Point3<f64>>> = (0..16)
                .map(|_| {
                    Some(Point3::new(
                        rng.random_range(-3.0..3.0),
                        rng.random_range(-3.0..3.0),
                        rng.random_range(-3.0..3.0),
                    ))
                })
                .collect();
            let ego = ego_joints(&cam, &m_we, &world, 95.0);
            // Independent truth: the homogeneous 4x4 product.
            let h: Matrix4<f64> = m_we.to_homogeneous();
            for (g, e) in world.iter().zip(&ego) {
                let g = g.unwrap();
                let want = h * Vector4::new(g.x, g.y, g.z, 1.0);
                let p = e.p_camera.unwrap();
                worst_m = worst_m.max((p.coords - want.xyz()).norm());
                *counts.entry(format!("{:?}", e.imaged)).or_insert(0) += 1;
                if let Some(px) = e.pixel {
                    // The pixel's ray is the joint's direction, and maps back to the pixel.
                    let ray = cam.unproject(&px).unwrap();
                    let d = p.coords.normalize();
                    worst_rad = worst_rad.max(ray.cross(&d).norm().atan2(ray.dot(&d)));
                    worst_px = worst_px.max((cam.project(&ray).unwrap() - px).norm());
                }
            }
        }
        eprintln!("worst {worst_m:.2e} m, {worst_px:.2e} px, {worst_rad:.2e} rad; {counts:?}");
        assert!(worst_m <= 1e-9, "{worst_m}");
        assert!(
            worst_px <= 1e-6 && worst_rad <= 1e-8,
            "{worst_px} px {worst_rad} rad"
        );
        for k in ["InImage", "OutsideImage", "OutsideCircle"] {
            assert!(counts.contains_key(k), "case {k} not exercised: {counts:?}");
        }
    }

    #[test]
    fn flags_of_known_directions_and_missing_joints() {
        let cam = headset();
        let id = Isometry3::identity();
        let world = [
            Some(Point3::new(0.0, 0.0, 1.0)),   // on the axis
            Some(Point3::new(1.0, 0.0, -0.05)), // 92.9 deg, to the side: inside the sensor
            Some(Point3::new(0.0, 1.0, -0.2)),  // 101 deg: outside the image circle
            Some(Point3::new(0.0, 1.0, 0.0)),   // 90 deg straight down: below the sensor's last row
            None,
        ];
        let e = ego_joints(&cam, &id, &world, 95.0);
        let flags: Vec<Imaged> = e.iter().map(|j| j.imaged).collect();
        assert_eq!(
            flags,
            [
                Imaged::InImage,
                Imaged::InImage,
                Imaged::OutsideCircle,
                Imaged::OutsideImage,
                Imaged::Missing
            ]
        );
    }
}
