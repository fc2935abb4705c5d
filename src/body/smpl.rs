//! The SMPL body model: loading a user's model `.npz` (the keys of the official release once
//! converted from its pickle) and the forward pass in Rust: shape blend shapes, joint
//! regression, pose blend shapes, forward kinematics and linear blend skinning.
//!
//! Model frame as in SMPL: metres, y up. The model file is the user's own; hmdkit never ships it.

use std::path::Path;

use anyhow::{Result, bail, ensure};
use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use rayon::prelude::*;

use super::npz::{Npz, NpzOut};

/// An SMPL-layout body model (24 joints).
#[derive(Debug, Clone)]
pub struct SmplModel {
    /// Rest vertices, `V x 3`.
    pub v_template: Vec<Vector3<f64>>,
    /// Shape directions, `[v][c][b]` flattened (`V x 3 x B`).
    pub shapedirs: Vec<f64>,
    /// Shape coefficients the model has (`B`).
    pub num_betas: usize,
    /// Pose-corrective directions, `V x 3 x 207`.
    pub posedirs: Vec<f64>,
    /// Joint regressor, `24 x V`, dense.
    pub j_regressor: Vec<f64>,
    /// Skinning weights, `V x 24`.
    pub weights: Vec<f64>,
    /// Parent of each joint (`None` for the root).
    pub parents: Vec<Option<usize>>,
    /// Triangles (vertex indices).
    pub faces: Vec<[u32; 3]>,
}

/// Joints of SMPL.
pub const NUM_JOINTS: usize = 24;
const POSE_BASIS: usize = 9 * (NUM_JOINTS - 1);

/// One posed body.
#[derive(Debug, Clone)]
pub struct Posed {
    /// Vertices after skinning and the global transform, metres.
    pub vertices: Vec<Point3<f64>>,
    /// The 24 posed joints (forward-kinematics origins), metres.
    pub joints: Vec<Point3<f64>>,
}

/// Axis-angle vector to rotation matrix (Rodrigues).
pub fn rodrigues(w: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::from_scaled_axis(*w).into_inner()
}

impl SmplModel {
    /// Vertices of the template mesh (6,890 for SMPL).
    pub fn vertex_count(&self) -> usize {
        self.v_template.len()
    }

    /// Load an SMPL model `.npz`: `v_template (V,3)`, `shapedirs (V,3,B)`, `posedirs (V,3,207)`,
    /// `J_regressor (24,V)`, `weights (V,24)`, `kintree_table (2,24)`, `f (F,3)`.
    pub fn load(path: &Path) -> std::result::Result<Self, crate::error::FileError> {
        Self::load_inner(path).map_err(|e| crate::error::FileError::malformed(path, e))
    }

    fn load_inner(path: &Path) -> Result<Self> {
        let mut z = Npz::open(path)?;
        let vt = z.f64("v_template")?;
        ensure!(
            vt.shape.len() == 2 && vt.shape[1] == 3,
            "v_template has shape {:?}, expected (V, 3)",
            vt.shape
        );
        let nv = vt.shape[0];
        let check = |name: &str, shape: &[usize], want: &[Option<usize>]| -> Result<()> {
            let ok = shape.len() == want.len()
                && shape
                    .iter()
                    .zip(want)
                    .all(|(s, w)| w.is_none_or(|w| *s == w));
            if !ok {
                let w: Vec<String> = want
                    .iter()
                    .map(|w| w.map_or("B".to_string(), |w| w.to_string()))
                    .collect();
                bail!("{name} has shape {shape:?}, expected ({})", w.join(", "));
            }
            Ok(())
        };
        let sd = z.f64("shapedirs")?;
        check("shapedirs", &sd.shape, &[Some(nv), Some(3), None])?;
        let pd = z.f64("posedirs")?;
        check(
            "posedirs",
            &pd.shape,
            &[Some(nv), Some(3), Some(POSE_BASIS)],
        )?;
        let jr = z.f64("J_regressor")?;
        check("J_regressor", &jr.shape, &[Some(NUM_JOINTS), Some(nv)])?;
        let w = z.f64("weights")?;
        check("weights", &w.shape, &[Some(nv), Some(NUM_JOINTS)])?;
        let kt = z.i64("kintree_table")?;
        check("kintree_table", &kt.shape, &[Some(2), Some(NUM_JOINTS)])?;
        let f = z.i64("f")?;
        check("f", &f.shape, &[None, Some(3)])?;
        for (name, d) in [
            ("v_template", &vt.data),
            ("shapedirs", &sd.data),
            ("posedirs", &pd.data),
            ("J_regressor", &jr.data),
            ("weights", &w.data),
        ] {
            ensure!(
                d.iter().all(|x| x.is_finite()),
                "{name} holds NaN or infinity"
            );
        }
        let parents: Vec<Option<usize>> = kt.data[..NUM_JOINTS]
            .iter()
            .enumerate()
            .map(|(j, &q)| (j > 0 && q >= 0 && (q as usize) < NUM_JOINTS).then_some(q as usize))
            .collect();
        for (j, q) in parents.iter().enumerate().skip(1) {
            match q {
                Some(q) if *q < j => {}
                _ => bail!(
                    "kintree_table gives joint {j} the parent {:?}; parents must come first",
                    kt.data[j]
                ),
            }
        }
        let mut faces = Vec::with_capacity(f.shape[0]);
        for t in f.data.chunks(3) {
            ensure!(
                t.iter().all(|&i| i >= 0 && (i as usize) < nv),
                "face {t:?} refers to a vertex outside 0..{nv}"
            );
            faces.push([t[0] as u32, t[1] as u32, t[2] as u32]);
        }
        Ok(Self {
            v_template: vt
                .data
                .chunks(3)
                .map(|c| Vector3::new(c[0], c[1], c[2]))
                .collect(),
            num_betas: sd.shape[2],
            shapedirs: sd.data,
            posedirs: pd.data,
            j_regressor: jr.data,
            weights: w.data,
            parents,
            faces,
        })
    }

    /// Write the model in the same `.npz` layout.
    pub fn save(&self, path: &Path) -> Result<()> {
        let nv = self.vertex_count();
        let mut kt = vec![-1i64; 2 * NUM_JOINTS];
        for j in 0..NUM_JOINTS {
            kt[j] = self.parents[j].map_or(-1, |q| q as i64);
            kt[NUM_JOINTS + j] = j as i64;
        }
        NpzOut::default()
            .f64(
                "v_template",
                &[nv, 3],
                self.v_template
                    .iter()
                    .flat_map(|v| [v.x, v.y, v.z])
                    .collect(),
            )
            .f64(
                "shapedirs",
                &[nv, 3, self.num_betas],
                self.shapedirs.clone(),
            )
            .f64("posedirs", &[nv, 3, POSE_BASIS], self.posedirs.clone())
            .f64("J_regressor", &[NUM_JOINTS, nv], self.j_regressor.clone())
            .f64("weights", &[nv, NUM_JOINTS], self.weights.clone())
            .i64("kintree_table", &[2, NUM_JOINTS], kt)
            .i64(
                "f",
                &[self.faces.len(), 3],
                self.faces
                    .iter()
                    .flat_map(|f| f.map(|i| i as i64))
                    .collect(),
            )
            .write(path)
    }

    /// Rest vertices with the shape blend shapes of `betas` (missing betas are 0).
    pub fn shaped(&self, betas: &[f64]) -> Vec<Vector3<f64>> {
        let nb = betas.len().min(self.num_betas);
        self.v_template
            .iter()
            .enumerate()
            .map(|(v, t)| {
                let mut p = *t;
                for c in 0..3 {
                    let row = &self.shapedirs[(v * 3 + c) * self.num_betas..][..nb];
                    p[c] += row.iter().zip(betas).map(|(d, b)| d * b).sum::<f64>();
                }
                p
            })
            .collect()
    }

    /// Joints regressed from vertices.
    pub fn regress_joints(&self, vertices: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
        (0..NUM_JOINTS)
            .map(|j| {
                let row = &self.j_regressor[j * vertices.len()..][..vertices.len()];
                row.iter()
                    .zip(vertices)
                    .filter(|(w, _)| **w != 0.0)
                    .map(|(w, v)| v * *w)
                    .sum()
            })
            .collect()
    }

    /// The forward pass: `pose` is 24 axis-angle vectors (radians, joint 0 the global
    /// orientation), `betas` the shape. Vertices and joints in the model frame.
    pub fn forward(&self, pose: &[Vector3<f64>], betas: &[f64]) -> Result<Posed> {
        ensure!(
            pose.len() == NUM_JOINTS,
            "a pose has {NUM_JOINTS} axis-angle vectors, got {}",
            pose.len()
        );
        ensure!(
            pose.iter().all(|w| w.iter().all(|x| x.is_finite()))
                && betas.iter().all(|b| b.is_finite()),
            "the pose or shape holds NaN or infinity"
        );
        let shaped = self.shaped(betas);
        let rest_joints = self.regress_joints(&shaped);
        let rots: Vec<Matrix3<f64>> = pose.iter().map(rodrigues).collect();
        // Pose feature: (R_k - I) of joints 1..23, each row-major.
        let mut feat = [0.0; POSE_BASIS];
        for k in 1..NUM_JOINTS {
            let d = rots[k] - Matrix3::identity();
            for r in 0..3 {
                for c in 0..3 {
                    feat[(k - 1) * 9 + r * 3 + c] = d[(r, c)];
                }
            }
        }
        let g_rot = self.global_rotations_of(&rots);
        // Forward kinematics: the origin of every joint.
        let mut g_t = vec![Vector3::zeros(); NUM_JOINTS];
        for k in 0..NUM_JOINTS {
            g_t[k] = match self.parents[k] {
                None => rest_joints[k],
                Some(q) => g_rot[q] * (rest_joints[k] - rest_joints[q]) + g_t[q],
            };
        }
        // Skinning transforms: rest joint to posed joint.
        let a_t: Vec<Vector3<f64>> = (0..NUM_JOINTS)
            .map(|k| g_t[k] - g_rot[k] * rest_joints[k])
            .collect();
        // Vertices are independent: skinned in parallel (in order).
        let vertices = shaped
            .par_iter()
            .enumerate()
            .map(|(v, s)| {
                let mut p = *s;
                for c in 0..3 {
                    let row = &self.posedirs[(v * 3 + c) * POSE_BASIS..][..POSE_BASIS];
                    p[c] += row.iter().zip(&feat).map(|(d, f)| d * f).sum::<f64>();
                }
                let w = &self.weights[v * NUM_JOINTS..][..NUM_JOINTS];
                let mut rot = Matrix3::zeros();
                let mut t = Vector3::zeros();
                for k in 0..NUM_JOINTS {
                    if w[k] != 0.0 {
                        rot += g_rot[k] * w[k];
                        t += a_t[k] * w[k];
                    }
                }
                Point3::from(rot * p + t)
            })
            .collect();
        Ok(Posed {
            vertices,
            joints: g_t.into_iter().map(Point3::from).collect(),
        })
    }

    /// Each joint's rotation in the model frame for `pose` (24 axis-angle vectors): the
    /// product of its own and its ancestors' rotations. A headset rigid with the head turns
    /// with joint 15's.
    pub fn global_rotations(&self, pose: &[Vector3<f64>]) -> Vec<Matrix3<f64>> {
        self.global_rotations_of(&pose.iter().map(rodrigues).collect::<Vec<_>>())
    }

    fn global_rotations_of(&self, rots: &[Matrix3<f64>]) -> Vec<Matrix3<f64>> {
        let mut g = vec![Matrix3::identity(); NUM_JOINTS];
        for k in 0..NUM_JOINTS.min(rots.len()) {
            g[k] = match self.parents[k] {
                None => rots[k],
                Some(q) => g[q] * rots[k],
            };
        }
        g
    }

    /// Part of each vertex by the argmax of its skinning weights.
    pub fn parts_by_weights(&self) -> Vec<usize> {
        self.weights
            .chunks(NUM_JOINTS)
            .map(|w| {
                w.iter()
                    .enumerate()
                    .max_by(|a, b| a.1.total_cmp(b.1))
                    .map(|(k, _)| k)
                    .unwrap_or(0)
            })
            .collect()
    }
}

/// EasyMocap's global transform of an SMPL body: `x -> R(Rh) x + Th` (rotation about the
/// model origin), applied to vertices and joints.
pub fn apply_rh_th(posed: &mut Posed, rh: &Vector3<f64>, th: &Vector3<f64>) {
    let r = rodrigues(rh);
    for p in posed.vertices.iter_mut().chain(posed.joints.iter_mut()) {
        *p = Point3::from(r * p.coords + th);
    }
}
