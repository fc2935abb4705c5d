//! Per-joint visibility by ray casting against the posed body mesh (parry3d): a ray from the
//! camera centre to the joint; at its first hit on the mesh, the hit triangle's vertex nearest
//! the hit point decides: the joint is visible when that vertex belongs to a part serving the
//! joint. A joint is served by its own SMPL part and by its parent's (the two segments that
//! meet at it), since a joint sits where two parts join and a ray may reach it through either.

use std::path::Path;

use anyhow::{Result, bail, ensure};
use nalgebra::Point3;
use parry3d::math::Vector as PVec;
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{TriMesh, TriMeshFlags};

use crate::body::skeleton::SMPL_PARENTS;
use crate::body::smpl::{NUM_JOINTS, SmplModel};

/// SMPL part names as in the common `smpl_vert_segmentation.json`, in joint order.
pub const SMPL_PART_NAMES: [&str; NUM_JOINTS] = [
    "hips",
    "leftUpLeg",
    "rightUpLeg",
    "spine",
    "leftLeg",
    "rightLeg",
    "spine1",
    "leftFoot",
    "rightFoot",
    "spine2",
    "leftToeBase",
    "rightToeBase",
    "neck",
    "leftShoulder",
    "rightShoulder",
    "head",
    "leftArm",
    "rightArm",
    "leftForeArm",
    "rightForeArm",
    "leftHand",
    "rightHand",
    "leftHandIndex1",
    "rightHandIndex1",
];

/// The parts of every vertex, as bit masks over the 24 SMPL parts (boundary vertices may
/// belong to several).
#[derive(Debug, Clone, PartialEq)]
pub struct BodyParts {
    /// The part of each vertex.
    pub vertex_parts: Vec<u32>,
}

impl BodyParts {
    /// One part per vertex: the argmax of its skinning weights.
    pub fn from_weights(model: &SmplModel) -> Self {
        Self {
            vertex_parts: model.parts_by_weights().iter().map(|p| 1 << p).collect(),
        }
    }

    /// A segmentation file: a JSON object from part (an SMPL part name of
    /// [`SMPL_PART_NAMES`], `eyeballs` counting as `head`, or a joint index) to vertex indices.
    pub fn from_segmentation(
        path: &Path,
        vertex_count: usize,
    ) -> std::result::Result<Self, crate::error::FileError> {
        use crate::error::FileError;
        let text = crate::error::read_text(path)?;
        let v: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&text)
            .map_err(|e| FileError::invalid(path, "not a JSON object of part -> vertex list", e))?;
        Self::from_json(&v, vertex_count).map_err(|e| FileError::malformed(path, e))
    }

    fn from_json(
        v: &serde_json::Map<String, serde_json::Value>,
        vertex_count: usize,
    ) -> Result<Self> {
        let mut vertex_parts = vec![0u32; vertex_count];
        for (name, list) in v {
            let part = match name.as_str() {
                "eyeballs" => 15,
                n => match SMPL_PART_NAMES.iter().position(|x| *x == n) {
                    Some(k) => k,
                    None => match n.parse::<usize>() {
                        Ok(k) if k < NUM_JOINTS => k,
                        _ => bail!("unknown part '{n}' (SMPL part names or 0..23)"),
                    },
                },
            };
            let Some(ids) = list.as_array() else {
                bail!("part '{name}' is not a list of vertex indices");
            };
            for id in ids {
                match id.as_u64() {
                    Some(i) if (i as usize) < vertex_count => vertex_parts[i as usize] |= 1 << part,
                    _ => bail!("part '{name}' lists {id}, not a vertex index below {vertex_count}"),
                }
            }
        }
        if let Some(v) = vertex_parts.iter().position(|m| *m == 0) {
            bail!("vertex {v} is in no part");
        }
        Ok(Self { vertex_parts })
    }
}

/// The parts that serve SMPL joint `j`: its own and its parent's.
pub fn serving_parts(j: usize) -> u32 {
    let own = 1u32 << j;
    match SMPL_PARENTS[j] {
        q if q >= 0 => own | (1 << q),
        _ => own,
    }
}

/// The parts serving each of the 16 joints (the SMPL-24 mapping's joints; see
/// [`serving_parts`]).
pub fn serving_parts_of_joints() -> [u32; 16] {
    use crate::body::skeleton::{Source, smpl24};
    smpl24().sources.map(|s| match s {
        Source::Joint(j) => serving_parts(j),
        Source::Mean(ids) => ids.iter().map(|j| serving_parts(*j)).fold(0, |a, b| a | b),
    })
}

/// A mesh that follows the body from frame to frame (the BVH is refitted, not rebuilt).
pub struct BodyMesh {
    mesh: TriMesh,
    faces: Vec<[u32; 3]>,
}

fn pvec(p: &Point3<f64>) -> PVec {
    PVec::new(p.x as f32, p.y as f32, p.z as f32)
}

impl BodyMesh {
    /// A mesh of these vertices and faces, ready for ray casts; an error names a bad face.
    pub fn new(vertices: &[Point3<f64>], faces: &[[u32; 3]]) -> Result<Self> {
        ensure!(!faces.is_empty(), "the body mesh has no faces");
        let mesh = TriMesh::with_flags(
            vertices.iter().map(pvec).collect(),
            faces.to_vec(),
            TriMeshFlags::DEFORMABLE,
        )
        .map_err(|e| anyhow::anyhow!("invalid body mesh: {e:?}"))?;
        Ok(Self {
            mesh,
            faces: faces.to_vec(),
        })
    }

    /// Move the vertices (same count and faces); the BVH is refitted.
    pub fn set_vertices(&mut self, vertices: &[Point3<f64>]) -> Result<()> {
        ensure!(
            vertices.len() == self.mesh.vertices().len(),
            "{} vertices given for a body mesh of {}",
            vertices.len(),
            self.mesh.vertices().len()
        );
        let v: Vec<PVec> = vertices.iter().map(pvec).collect();
        self.mesh.set_vertices(&v);
        Ok(())
    }

    /// First hit of the ray from the origin towards `target` before reaching it: the hit
    /// triangle and point.
    pub fn first_hit(&self, target: &Point3<f64>) -> Option<(usize, Point3<f64>)> {
        let d = target.coords.norm();
        if d <= 0.0 {
            return None;
        }
        let dir = target.coords / d;
        let ray = Ray::new(PVec::ZERO, pvec(&Point3::from(dir)));
        let hit = self
            .mesh
            .cast_local_ray_and_get_normal(&ray, d as f32, false)?;
        let t = hit.time_of_impact as f64;
        Some((hit.subshape as usize, Point3::from(dir * t)))
    }

    /// Whether the ray from the origin along `dir` hits the mesh at all.
    pub fn hit_along(&self, dir: &nalgebra::Vector3<f64>) -> bool {
        let d = dir.normalize();
        let ray = Ray::new(PVec::ZERO, PVec::new(d.x as f32, d.y as f32, d.z as f32));
        self.mesh
            .cast_local_ray_and_get_normal(&ray, f32::MAX, false)
            .is_some()
    }

    /// Visibility of each camera-frame joint (`None` for missing joints) with its serving
    /// parts: see the module documentation. `vertices` are the mesh's current vertices.
    pub fn joint_visibility(
        &self,
        vertices: &[Point3<f64>],
        parts: &BodyParts,
        joints: &[(Option<Point3<f64>>, u32)],
    ) -> Vec<Option<bool>> {
        joints
            .iter()
            .map(|(j, serving)| {
                let j = (*j)?;
                Some(match self.first_hit(&j) {
                    None => true,
                    Some((tri, at)) => {
                        let v = nearest_vertex(&self.faces[tri], vertices, &at);
                        parts.vertex_parts[v] & serving != 0
                    }
                })
            })
            .collect()
    }
}

/// The vertex of `face` nearest `p`.
pub fn nearest_vertex(face: &[u32; 3], vertices: &[Point3<f64>], p: &Point3<f64>) -> usize {
    *face
        .iter()
        .min_by(|a, b| {
            (vertices[**a as usize] - p)
                .norm_squared()
                .total_cmp(&(vertices[**b as usize] - p).norm_squared())
        })
        .expect("three vertices") as usize
}

/// The brute-force reference of [`BodyMesh::first_hit`]: every triangle tested (Möller-Trumbore
/// in f64), the nearest hit before the target kept.
pub fn first_hit_brute_force(
    vertices: &[Point3<f64>],
    faces: &[[u32; 3]],
    target: &Point3<f64>,
) -> Option<(usize, Point3<f64>)> {
    let d = target.coords.norm();
    let dir = target.coords / d;
    let mut best: Option<(usize, f64)> = None;
    for (k, f) in faces.iter().enumerate() {
        let (a, b, c) = (
            vertices[f[0] as usize].coords,
            vertices[f[1] as usize].coords,
            vertices[f[2] as usize].coords,
        );
        let (e1, e2) = (b - a, c - a);
        let pv = dir.cross(&e2);
        let det = e1.dot(&pv);
        if det.abs() < 1e-14 {
            continue;
        }
        let inv = 1.0 / det;
        let u = (-a).dot(&pv) * inv;
        if !(0.0..=1.0).contains(&u) {
            continue;
        }
        let q = (-a).cross(&e1);
        let v = dir.dot(&q) * inv;
        if v < 0.0 || u + v > 1.0 {
            continue;
        }
        let t = e2.dot(&q) * inv;
        if t > 0.0 && t < d && best.is_none_or(|b| t < b.1) {
            best = Some((k, t));
        }
    }
    best.map(|(k, t)| (k, Point3::from(dir * t)))
}
