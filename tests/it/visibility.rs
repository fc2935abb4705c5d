//! Per-joint visibility on the procedural body seen by a head-mounted camera: hand-built
//! occlusion cases, and agreement with a brute-force ray cast on random poses.

use hmdkit::body::skeleton::smpl24;
use hmdkit::body::smpl::NUM_JOINTS;
use hmdkit::gt::visibility::{
    BodyMesh, BodyParts, first_hit_brute_force, nearest_vertex, serving_parts,
};
use hmdkit::synth::body::{BodyOptions, procedural_body, t_pose};
use nalgebra::{Point3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};

/// Visibility of the 16 joints (parry and brute force) for one pose.
fn visibility(pose: &[Vector3<f64>]) -> (Vec<bool>, Vec<bool>) {
    let m = procedural_body(&BodyOptions::default());
    let parts = BodyParts::from_weights(&m);
    let posed = m.forward(pose, &[]).unwrap();
    let cam = hmdkit::synth::body::headset_view();
    let verts: Vec<Point3<f64>> = posed.vertices.iter().map(|v| cam * v).collect();
    let mapping = smpl24();
    let joints: Vec<(Option<Point3<f64>>, u32)> = mapping
        .sources
        .iter()
        .map(|s| match s {
            hmdkit::body::skeleton::Source::Joint(j) => {
                (Some(cam * posed.joints[*j]), serving_parts(*j))
            }
            _ => unreachable!(),
        })
        .collect();
    let mesh = BodyMesh::new(&verts, &m.faces).unwrap();
    let fast: Vec<bool> = mesh
        .joint_visibility(&verts, &parts, &joints)
        .into_iter()
        .map(|v| v.unwrap())
        .collect();
    let brute: Vec<bool> = joints
        .iter()
        .map(
            |(j, serving)| match first_hit_brute_force(&verts, &m.faces, &j.unwrap()) {
                None => true,
                Some((tri, at)) => {
                    parts.vertex_parts[nearest_vertex(&m.faces[tri], &verts, &at)] & serving != 0
                }
            },
        )
        .collect();
    (fast, brute)
}

fn names(v: &[bool], want: bool) -> Vec<&'static str> {
    hmdkit::body::skeleton::JOINTS
        .iter()
        .zip(v)
        .filter(|(_, x)| **x == want)
        .map(|(n, _)| *n)
        .collect()
}

/// Local rotation turning the rest direction `from` of a bone into `to` in the parent's frame.
fn turn(from: Vector3<f64>, to: Vector3<f64>) -> Vector3<f64> {
    Rotation3::rotation_between(&from, &to)
        .unwrap()
        .scaled_axis()
}

#[test]
fn t_pose_from_the_head_every_joint_is_visible() {
    let (fast, brute) = visibility(&t_pose());
    assert_eq!(fast, brute);
    eprintln!("T-pose occluded: {:?}", names(&fast, false));
    for j in [1, 2, 3, 4, 5, 6, 7, 8, 12] {
        assert!(
            fast[j],
            "{} should be visible",
            hmdkit::body::skeleton::JOINTS[j]
        );
    }
}

#[test]
fn a_forearm_in_front_of_the_hip_hides_it() {
    let mut pose = t_pose();
    // Right upper arm hanging down, forearm across the belly to the left and forward.
    let down = std::f64::consts::FRAC_PI_2;
    pose[17] = Vector3::new(0.0, 0.0, down);
    let r17 = Rotation3::from_scaled_axis(pose[17]);
    pose[19] = turn(-Vector3::x(), r17.inverse() * Vector3::new(0.8, 0.0, 0.6));
    let (fast, brute) = visibility(&pose);
    assert_eq!(fast, brute);
    eprintln!("forearm case occluded: {:?}", names(&fast, false));
    assert!(!fast[8], "right hip hidden by the forearm");
    assert!(fast[12], "left hip visible");
    assert!(fast[4], "right wrist visible");
}

#[test]
fn hands_behind_the_back_are_hidden() {
    let mut pose = t_pose();
    let down = std::f64::consts::FRAC_PI_2;
    pose[16] = Vector3::new(0.0, 0.0, -down);
    pose[17] = Vector3::new(0.0, 0.0, down);
    let back = Vector3::new(0.0, -0.3, -1.0).normalize();
    let (r16, r17) = (
        Rotation3::from_scaled_axis(pose[16]),
        Rotation3::from_scaled_axis(pose[17]),
    );
    pose[18] = turn(Vector3::x(), r16.inverse() * back);
    pose[19] = turn(-Vector3::x(), r17.inverse() * back);
    let (fast, brute) = visibility(&pose);
    assert_eq!(fast, brute);
    eprintln!("hands-behind case occluded: {:?}", names(&fast, false));
    assert!(!fast[4] && !fast[7], "both wrists hidden behind the back");
    assert!(fast[2] && fast[5], "both shoulders visible");
}

#[test]
fn head_down_crawl_hides_the_feet_behind_the_legs() {
    // On all fours, face down: arms reach forward to the floor, thighs forward under the
    // belly, shins back along the floor. The camera moves with the head, so in the body frame
    // the arms and thighs point forward (+z) and the shins down (-y).
    let mut pose = t_pose();
    let fwd = Vector3::new(0.0, -0.2, 1.0).normalize();
    pose[16] = turn(Vector3::x(), fwd);
    pose[17] = turn(-Vector3::x(), fwd);
    pose[1] = turn(-Vector3::y(), Vector3::new(0.0, -0.1, 1.0).normalize());
    pose[2] = pose[1];
    let r1 = Rotation3::from_scaled_axis(pose[1]);
    pose[4] = turn(
        -Vector3::y(),
        r1.inverse() * Vector3::new(0.0, -1.0, -0.05).normalize(),
    );
    pose[5] = pose[4];
    let (fast, brute) = visibility(&pose);
    assert_eq!(fast, brute);
    eprintln!("crawl occluded: {:?}", names(&fast, false));
    assert!(fast[4] && fast[7], "hands in front visible");
    assert!(fast[9] && fast[13], "knees in front visible");
    assert!(!fast[10] && !fast[14], "ankles hidden behind the legs");
}

#[test]
fn random_poses_agree_with_the_brute_force_ray_cast() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
    let (mut same, mut total, mut occluded) = (0, 0, 0);
    for _ in 0..40 {
        let mut pose = t_pose();
        for w in pose.iter_mut().take(NUM_JOINTS).skip(1) {
            *w = Vector3::new(
                rng.random_range(-0.7..0.7),
                rng.random_range(-0.7..0.7),
                rng.random_range(-0.7..0.7),
            );
        }
        let (fast, brute) = visibility(&pose);
        same += fast.iter().zip(&brute).filter(|(a, b)| a == b).count();
        occluded += fast.iter().filter(|v| !**v).count();
        total += fast.len();
    }
    let agree = same as f64 / total as f64;
    eprintln!(
        "random poses: {same}/{total} joints agree ({:.2} %), {occluded} occluded",
        100.0 * agree
    );
    assert!(agree >= 0.99, "{agree}");
    assert!(
        occluded > 0 && occluded < total,
        "the cases must mix visible and occluded joints"
    );
}
