//! Body masks by rasterisation against a per-pixel ray cast, through the authors' headset
//! model, on the procedural body in several poses.

use crate::common;

use hmdkit::camera::Camera;
use hmdkit::gt::mask::{agreement, mask_by_ray_casting, rasterize_mask};
use hmdkit::gt::visibility::BodyMesh;
use hmdkit::synth::body::{BodyOptions, headset_view, procedural_body, t_pose};
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};

#[test]
fn rasterised_masks_agree_with_ray_casting_on_995_permille_of_pixels() {
    let camera = Camera::Scaramuzza(common::headset());
    let m = procedural_body(&BodyOptions::default());
    let view = headset_view();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut poses = vec![t_pose()];
    for _ in 0..3 {
        let mut p = t_pose();
        for w in p.iter_mut().skip(1) {
            *w = Vector3::new(
                rng.random_range(-0.6..0.6),
                rng.random_range(-0.6..0.6),
                rng.random_range(-0.6..0.6),
            );
        }
        poses.push(p);
    }
    for (k, pose) in poses.iter().enumerate() {
        let posed = m.forward(pose, &[]).unwrap();
        let verts: Vec<Point3<f64>> = posed.vertices.iter().map(|v| view * v).collect();
        let fast = rasterize_mask(&camera, &verts, &m.faces);
        let mesh = BodyMesh::new(&verts, &m.faces).unwrap();
        let reference = mask_by_ray_casting(&camera, &mesh);
        let (same, iou) = agreement(&fast, &reference);
        eprintln!(
            "pose {k}: {} body pixels (reference {}), agreement {:.4} %, IoU {:.4}",
            fast.count(),
            reference.count(),
            100.0 * same,
            iou
        );
        assert!(
            reference.count() > 10_000,
            "the body fills part of the image"
        );
        assert!(same >= 0.995, "pose {k}: {same}");
        assert!(iou >= 0.98, "pose {k}: IoU {iou}");
    }
}
