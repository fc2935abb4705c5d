//! A procedural body in the SMPL layout, so that the real model path (loading, LBS,
//! visibility, masks) runs without the licensed SMPL files: the 24-joint SMPL skeleton in a
//! T-pose, one closed ellipsoid per body part, one-hot skinning weights (the part's joint),
//! and a joint regressor that picks one extra vertex placed at each rest joint.

use nalgebra::{Point3, Rotation3, Unit, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use crate::body::skeleton::SMPL_PARENTS;
use crate::body::smpl::{NUM_JOINTS, SmplModel};

/// Rest joints in the SMPL frame (metres, y up, the body facing +z, its left at +x).
pub const REST_JOINTS: [[f64; 3]; NUM_JOINTS] = [
    [0.0, 0.0, 0.0],       // 0 pelvis
    [0.09, -0.08, 0.0],    // 1 left hip
    [-0.09, -0.08, 0.0],   // 2 right hip
    [0.0, 0.10, -0.01],    // 3 spine1
    [0.10, -0.46, 0.0],    // 4 left knee
    [-0.10, -0.46, 0.0],   // 5 right knee
    [0.0, 0.22, -0.01],    // 6 spine2
    [0.10, -0.86, -0.02],  // 7 left ankle
    [-0.10, -0.86, -0.02], // 8 right ankle
    [0.0, 0.28, 0.0],      // 9 spine3
    [0.10, -0.91, 0.10],   // 10 left foot (toe base)
    [-0.10, -0.91, 0.10],  // 11 right foot
    [0.0, 0.48, -0.01],    // 12 neck
    [0.07, 0.40, 0.0],     // 13 left collar
    [-0.07, 0.40, 0.0],    // 14 right collar
    [0.0, 0.56, 0.03],     // 15 head (skull base)
    [0.18, 0.42, -0.01],   // 16 left shoulder
    [-0.18, 0.42, -0.01],  // 17 right shoulder
    [0.44, 0.42, -0.02],   // 18 left elbow
    [-0.44, 0.42, -0.02],  // 19 right elbow
    [0.68, 0.42, -0.02],   // 20 left wrist
    [-0.68, 0.42, -0.02],  // 21 right wrist
    [0.77, 0.42, -0.02],   // 22 left hand
    [-0.77, 0.42, -0.02],  // 23 right hand
];

/// A body part's solid: an ellipsoid from joint `a` towards `b` (or a sphere at `a` when
/// `b` is `None`), of the given radius, skinned to joint `part`.
struct Segment {
    part: usize,
    a: usize,
    b: Option<usize>,
    radius: f64,
}

const SEGMENTS: [Segment; 25] = [
    Segment {
        part: 0,
        a: 1,
        b: Some(2),
        radius: 0.12,
    },
    Segment {
        part: 3,
        a: 3,
        b: Some(6),
        radius: 0.12,
    },
    Segment {
        part: 6,
        a: 6,
        b: Some(9),
        radius: 0.13,
    },
    Segment {
        part: 9,
        a: 9,
        b: Some(12),
        radius: 0.14,
    },
    Segment {
        part: 12,
        a: 12,
        b: Some(15),
        radius: 0.055,
    },
    Segment {
        part: 15,
        a: 15,
        b: None,
        radius: 0.11,
    },
    Segment {
        part: 13,
        a: 13,
        b: Some(16),
        radius: 0.055,
    },
    Segment {
        part: 14,
        a: 14,
        b: Some(17),
        radius: 0.055,
    },
    Segment {
        part: 16,
        a: 16,
        b: Some(18),
        radius: 0.05,
    },
    Segment {
        part: 17,
        a: 17,
        b: Some(19),
        radius: 0.05,
    },
    Segment {
        part: 18,
        a: 18,
        b: Some(20),
        radius: 0.04,
    },
    Segment {
        part: 19,
        a: 19,
        b: Some(21),
        radius: 0.04,
    },
    Segment {
        part: 20,
        a: 20,
        b: Some(22),
        radius: 0.035,
    },
    Segment {
        part: 21,
        a: 21,
        b: Some(23),
        radius: 0.035,
    },
    Segment {
        part: 22,
        a: 22,
        b: None,
        radius: 0.03,
    },
    Segment {
        part: 23,
        a: 23,
        b: None,
        radius: 0.03,
    },
    Segment {
        part: 1,
        a: 1,
        b: Some(4),
        radius: 0.075,
    },
    Segment {
        part: 2,
        a: 2,
        b: Some(5),
        radius: 0.075,
    },
    Segment {
        part: 4,
        a: 4,
        b: Some(7),
        radius: 0.055,
    },
    Segment {
        part: 5,
        a: 5,
        b: Some(8),
        radius: 0.055,
    },
    Segment {
        part: 7,
        a: 7,
        b: Some(10),
        radius: 0.045,
    },
    Segment {
        part: 8,
        a: 8,
        b: Some(11),
        radius: 0.045,
    },
    Segment {
        part: 10,
        a: 10,
        b: None,
        radius: 0.04,
    },
    Segment {
        part: 11,
        a: 11,
        b: None,
        radius: 0.04,
    },
    // The chest between the shoulders, so that the torso is closed up to the collars.
    Segment {
        part: 9,
        a: 13,
        b: Some(14),
        radius: 0.10,
    },
];

/// Options of [`procedural_body`].
#[derive(Debug, Clone)]
pub struct BodyOptions {
    /// Rings and meridians of each ellipsoid.
    pub rings: usize,
    /// Meridians of each ellipsoid.
    pub meridians: usize,
    /// Shape directions (10); the first three scale height, width and depth.
    pub num_betas: usize,
    /// Random pose-corrective directions of this standard deviation (metres; 0 for none).
    pub posedir_sigma: f64,
    /// Seed of the random shape and pose directions.
    pub seed: u64,
}

impl Default for BodyOptions {
    fn default() -> Self {
        Self {
            rings: 12,
            meridians: 24,
            num_betas: 10,
            posedir_sigma: 0.0,
            seed: 1,
        }
    }
}

/// The ellipsoids of [`SEGMENTS`]: vertices, their parts, faces, and per segment its two pole
/// vertices (towards `b`, towards `a`) with the ellipsoid's centre, axis and half length.
#[allow(clippy::type_complexity)]
fn ellipsoids(
    rings: usize,
    meridians: &[usize],
) -> (
    Vec<Vector3<f64>>,
    Vec<usize>,
    Vec<[u32; 3]>,
    Vec<(u32, u32, Vector3<f64>, Vector3<f64>, f64)>,
) {
    let joints: Vec<Vector3<f64>> = REST_JOINTS.iter().map(|j| Vector3::from(*j)).collect();
    let mut verts: Vec<Vector3<f64>> = Vec::new();
    let mut part_of: Vec<usize> = Vec::new();
    let mut faces: Vec<[u32; 3]> = Vec::new();
    let mut poles = Vec::new();
    for (si, s) in SEGMENTS.iter().enumerate() {
        let a = joints[s.a];
        let (centre, axis, half) = match s.b {
            Some(b) => {
                let d = joints[b] - a;
                (a + d / 2.0, d.normalize(), d.norm() / 2.0 + 0.5 * s.radius)
            }
            // The head's sphere sits above the skull base.
            None if s.part == 15 => (a + Vector3::new(0.0, 0.08, 0.0), Vector3::y(), s.radius),
            None => (a, Vector3::y(), s.radius),
        };
        // Ellipsoid frame: local z along the segment.
        let rot = Rotation3::rotation_between(&Vector3::z(), &axis).unwrap_or_else(|| {
            Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::x()), std::f64::consts::PI)
        });
        let base = verts.len() as u32;
        let (nr, nm) = (rings.max(3), meridians[si].max(3));
        let point = |u: f64, v: f64| {
            let (st, ct) = u.sin_cos();
            let (sp, cp) = v.sin_cos();
            centre + rot * Vector3::new(s.radius * st * cp, s.radius * st * sp, half * ct)
        };
        verts.push(point(0.0, 0.0));
        for i in 1..nr {
            for k in 0..nm {
                let u = std::f64::consts::PI * i as f64 / nr as f64;
                let v = std::f64::consts::TAU * k as f64 / nm as f64;
                verts.push(point(u, v));
            }
        }
        verts.push(point(std::f64::consts::PI, 0.0));
        let n_here = 2 + (nr - 1) * nm;
        part_of.extend(std::iter::repeat_n(s.part, n_here));
        let ring = |i: usize, k: usize| base + 1 + ((i - 1) * nm + k % nm) as u32;
        let (top, bottom) = (base, base + n_here as u32 - 1);
        poles.push((top, bottom, centre, axis, half));
        for k in 0..nm {
            faces.push([top, ring(1, k), ring(1, k + 1)]);
            for i in 1..nr - 1 {
                faces.push([ring(i, k), ring(i + 1, k), ring(i + 1, k + 1)]);
                faces.push([ring(i, k), ring(i + 1, k + 1), ring(i, k + 1)]);
            }
            faces.push([ring(nr - 1, k), bottom, ring(nr - 1, k + 1)]);
        }
    }
    // The torso is shallower than wide: depth (z) half the width.
    for (v, p) in verts.iter_mut().zip(&part_of) {
        if [0, 3, 6, 9].contains(p) {
            v.z = -0.01 + (v.z + 0.01) * 0.5;
        }
    }
    (verts, part_of, faces, poles)
}

/// Skinning weights, shape and pose directions around given vertices, parts, faces and joint
/// regressor (`24 x V`).
fn finish_model(
    verts: Vec<Vector3<f64>>,
    part_of: &[usize],
    faces: Vec<[u32; 3]>,
    j_regressor: Vec<f64>,
    opts: &BodyOptions,
) -> SmplModel {
    let nv = verts.len();
    let mut weights = vec![0.0; nv * NUM_JOINTS];
    for (v, p) in part_of.iter().enumerate() {
        weights[v * NUM_JOINTS + p] = 1.0;
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.seed);
    let nb = opts.num_betas;
    let small = Normal::new(0.0, 0.004).expect("sigma");
    let mut shapedirs = vec![0.0; nv * 3 * nb];
    for (v, p) in verts.iter().enumerate() {
        for c in 0..3 {
            for b in 0..nb {
                shapedirs[(v * 3 + c) * nb + b] = if b < 3 {
                    if b == c { 0.04 * p[c] } else { 0.0 }
                } else {
                    small.sample(&mut rng)
                };
            }
        }
    }
    let mut posedirs = vec![0.0; nv * 3 * 207];
    if opts.posedir_sigma > 0.0 {
        let n = Normal::new(0.0, opts.posedir_sigma).expect("sigma");
        for x in posedirs.iter_mut() {
            *x = n.sample(&mut rng);
        }
    }
    SmplModel {
        v_template: verts,
        shapedirs,
        num_betas: nb,
        posedirs,
        j_regressor,
        weights,
        parents: SMPL_PARENTS
            .iter()
            .map(|&q| (q >= 0).then_some(q as usize))
            .collect(),
        faces,
    }
}

/// The procedural body (see the module documentation).
pub fn procedural_body(opts: &BodyOptions) -> SmplModel {
    let (mut verts, mut part_of, faces, _) = ellipsoids(opts.rings, &[opts.meridians; 25]);
    let joints: Vec<Vector3<f64>> = REST_JOINTS.iter().map(|j| Vector3::from(*j)).collect();
    // One vertex at each rest joint (in no face): the regressor picks it.
    let joint_vertex0 = verts.len();
    for (k, j) in joints.iter().enumerate() {
        verts.push(*j);
        part_of.push(k);
    }
    let nv = verts.len();
    let mut j_regressor = vec![0.0; NUM_JOINTS * nv];
    for k in 0..NUM_JOINTS {
        j_regressor[k * nv + joint_vertex0 + k] = 1.0;
    }
    finish_model(verts, &part_of, faces, j_regressor, opts)
}

/// The procedural body as one closed surface of exactly SMPL's size, 6890 vertices and 13776
/// faces, for benchmarks: the ellipsoids (13 rings, 22 or 23 meridians), joined along a
/// spanning tree of nearest neighbours by short triangular tubes where they meet (a union of
/// separate closed parts would have 4 faces fewer per part than one closed surface). Joints are
/// regressed exactly as affine combinations of four vertices of the joint's part.
pub fn smpl_sized_body() -> SmplModel {
    let nr = 13;
    let mut meridians = [23usize; 25];
    meridians[20..].iter_mut().for_each(|m| *m = 22);
    let (verts, part_of, faces, poles) = ellipsoids(nr, &meridians);
    // Faces of segment k: a contiguous range.
    let mut ranges = Vec::new();
    let mut at = 0;
    for m in meridians {
        ranges.push(at..at + 2 * m * (nr - 1));
        at += 2 * m * (nr - 1);
    }
    let joints: Vec<Vector3<f64>> = REST_JOINTS.iter().map(|j| Vector3::from(*j)).collect();
    let centroid =
        |f: &[u32; 3]| (verts[f[0] as usize] + verts[f[1] as usize] + verts[f[2] as usize]) / 3.0;
    let mut removed = vec![false; faces.len()];
    let nearest_free = |seg: usize, p: Vector3<f64>, removed: &mut Vec<bool>| -> usize {
        let f = ranges[seg]
            .clone()
            .filter(|f| !removed[*f])
            .min_by(|a, b| {
                let da = (centroid(&faces[*a]) - p).norm();
                let db = (centroid(&faces[*b]) - p).norm();
                da.total_cmp(&db)
            })
            .expect("a free face");
        removed[f] = true;
        f
    };
    // Vertices of each segment, and a spanning tree by the closest vertex pairs (Prim): the
    // tube of each tree edge starts at the faces nearest the middle of that pair.
    let mut seg_verts = Vec::new();
    let mut at = 0usize;
    for m in meridians {
        let n = 2 + (nr - 1) * m;
        seg_verts.push(at..at + n);
        at += n;
    }
    let gap = |s: usize, t: usize| -> (f64, Vector3<f64>) {
        let mut best = (f64::INFINITY, Vector3::zeros());
        for i in seg_verts[s].clone() {
            for j in seg_verts[t].clone() {
                let d = (verts[i] - verts[j]).norm();
                if d < best.0 {
                    best = (d, (verts[i] + verts[j]) / 2.0);
                }
            }
        }
        best
    };
    let n = SEGMENTS.len();
    let gaps: Vec<Vec<(f64, Vector3<f64>)>> = (0..n)
        .map(|s| (0..n).map(|t| gap(s, t)).collect())
        .collect();
    let mut joined = vec![false; n];
    joined[0] = true;
    let mut tubes = Vec::new();
    for _ in 1..n {
        let mut best = (f64::INFINITY, 0, 0, Vector3::zeros());
        for s in (0..n).filter(|s| joined[*s]) {
            for t in (0..n).filter(|t| !joined[*t]) {
                let (d, p) = gaps[s][t];
                if d < best.0 {
                    best = (d, s, t, p);
                }
            }
        }
        let (_, s, t, p) = best;
        joined[t] = true;
        let (fa, fb) = (
            nearest_free(s, p, &mut removed),
            nearest_free(t, p, &mut removed),
        );
        tubes.push((faces[fa], faces[fb]));
    }
    assert!(joined.iter().all(|j| *j), "the segments form one tree");
    let mut faces: Vec<[u32; 3]> = faces
        .iter()
        .zip(&removed)
        .filter(|(_, r)| !**r)
        .map(|(f, _)| *f)
        .collect();
    for (a, b) in tubes {
        // Pair the corners so that the tube is shortest, reversing b's winding.
        let b = [b[0], b[2], b[1]];
        let len = |r: usize| {
            (0..3)
                .map(|i| (verts[a[i] as usize] - verts[b[(i + r) % 3] as usize]).norm())
                .sum::<f64>()
        };
        let r = (0..3)
            .min_by(|x, y| len(*x).total_cmp(&len(*y)))
            .expect("3");
        let b = [b[r], b[(r + 1) % 3], b[(r + 2) % 3]];
        for i in 0..3 {
            let k = (i + 1) % 3;
            faces.push([a[i], b[i], a[k]]);
            faces.push([a[k], b[i], b[k]]);
        }
    }
    // Joint k: affine coordinates in four vertices of its part's ellipsoid (both poles and two
    // points of the middle ring, a quarter turn apart).
    let nv = verts.len();
    let mut j_regressor = vec![0.0; NUM_JOINTS * nv];
    for (k, joint) in joints.iter().enumerate() {
        let si = SEGMENTS
            .iter()
            .position(|s| s.part == k)
            .expect("a segment per part");
        let (top, bottom, ..) = poles[si];
        let ring = |i: usize, q: usize| top as usize + 1 + (i - 1) * meridians[si] + q;
        let idx = [
            top as usize,
            bottom as usize,
            ring(nr / 2, 0),
            ring(nr / 2, meridians[si] / 4),
        ];
        let mut m = nalgebra::Matrix4::zeros();
        for (c, i) in idx.iter().enumerate() {
            let v = verts[*i];
            m.set_column(c, &nalgebra::Vector4::new(v.x, v.y, v.z, 1.0));
        }
        let w = m
            .lu()
            .solve(&nalgebra::Vector4::new(joint.x, joint.y, joint.z, 1.0))
            .expect("four affinely independent vertices");
        for (c, i) in idx.iter().enumerate() {
            j_regressor[k * nv + i] = w[c];
        }
    }
    finish_model(verts, &part_of, faces, j_regressor, &BodyOptions::default())
}

/// Pose of the procedural body: 24 axis-angle vectors, all zero (the T-pose).
pub fn t_pose() -> Vec<Vector3<f64>> {
    vec![Vector3::zeros(); NUM_JOINTS]
}

/// The rest joint `k` as a point.
pub fn rest_joint(k: usize) -> Point3<f64> {
    Point3::from(REST_JOINTS[k])
}

/// `T_camera_from_body` of a headset on the procedural body: the camera 30 cm in front of the
/// face at eye height, looking down and a little forward, image x towards the body's right.
pub fn headset_view() -> nalgebra::Isometry3<f64> {
    let eye = Vector3::new(0.0, 0.66, 0.30);
    let z = Vector3::new(0.0, -1.0, 0.25).normalize();
    let x = Vector3::new(-1.0, 0.0, 0.0);
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_rows(&[
        x.transpose(),
        y.transpose(),
        z.transpose(),
    ]));
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&r);
    nalgebra::Isometry3::from_parts(nalgebra::Translation3::from(-(q * eye)), q)
}

#[cfg(test)]
mod tests {
    #[test]
    fn smpl_sized_body_is_one_closed_surface_of_smpls_size() {
        let m = super::smpl_sized_body();
        assert_eq!(m.v_template.len(), 6890);
        assert_eq!(m.faces.len(), 13776);
        // Every edge in exactly two faces, and V - E + F = 2: one closed genus-0 surface.
        let mut edges = std::collections::HashMap::new();
        for f in &m.faces {
            for i in 0..3 {
                let (a, b) = (f[i].min(f[(i + 1) % 3]), f[i].max(f[(i + 1) % 3]));
                *edges.entry((a, b)).or_insert(0) += 1;
            }
        }
        assert!(edges.values().all(|n| *n == 2));
        assert_eq!(6890 - edges.len() as i64 + 13776, 2);
        // The rest joints come back exactly, and posing works.
        let p = m.forward(&super::t_pose(), &[]).unwrap();
        for (k, j) in super::REST_JOINTS.iter().enumerate() {
            let d = (p.joints[k].coords - nalgebra::Vector3::from(*j)).norm();
            assert!(d < 1e-9, "joint {k}: {d}");
        }
    }
}
