//! EasyMocap motion outputs: `smpl/%06d.json` (`[{"id", "Rh", "Th", "poses", "shapes"}]`) and
//! `keypoints3d/%06d.json` (`[{"id", "keypoints3d": N x 4}]`, confidence in the last column).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

/// One person's SMPL parameters in one frame. EasyMocap writes each as a 1 x k nested list
/// (`[[x, y, z]]`); many other scripts write flat vectors (`[x, y, z]`): both are read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SmplParams {
    /// The person's id in the frame (EasyMocap's `id`).
    pub id: i64,
    /// Global rotation (axis-angle, 1x3).
    #[serde(rename = "Rh", deserialize_with = "rows")]
    pub rh: Vec<Vec<f64>>,
    /// Global translation (1x3, metres).
    #[serde(rename = "Th", deserialize_with = "rows")]
    pub th: Vec<Vec<f64>>,
    /// Body pose (1x72: 24 axis-angle vectors, or 1x69 without the root, which Rh then holds).
    #[serde(deserialize_with = "rows")]
    pub poses: Vec<Vec<f64>>,
    /// Shape coefficients (1 x betas).
    #[serde(deserialize_with = "rows")]
    pub shapes: Vec<Vec<f64>>,
}

/// A 1 x k array as EasyMocap writes it, or a flat vector taken as its one row.
fn rows<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Vec<Vec<f64>>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Rows {
        Nested(Vec<Vec<f64>>),
        Flat(Vec<f64>),
    }
    Ok(match Rows::deserialize(d)? {
        Rows::Nested(r) => r,
        Rows::Flat(v) => vec![v],
    })
}

impl SmplParams {
    fn vec3(v: &[Vec<f64>], what: &str) -> Result<Vector3<f64>> {
        let r = v.first().map(Vec::as_slice).unwrap_or_default();
        ensure!(r.len() == 3, "{what} has {} numbers, expected 3", r.len());
        Ok(Vector3::new(r[0], r[1], r[2]))
    }

    /// The global rotation `Rh` as one axis-angle vector.
    pub fn rh(&self) -> Result<Vector3<f64>> {
        Self::vec3(&self.rh, "Rh")
    }

    /// The global translation `Th`, metres.
    pub fn th(&self) -> Result<Vector3<f64>> {
        Self::vec3(&self.th, "Th")
    }

    /// The 24 axis-angle vectors (a 69-number pose gets a zero root).
    pub fn pose24(&self) -> Result<Vec<Vector3<f64>>> {
        let p = self.poses.first().map(Vec::as_slice).unwrap_or_default();
        let p: Vec<f64> = match p.len() {
            72 => p.to_vec(),
            69 => [&[0.0; 3][..], p].concat(),
            n if n > 72 => p[..72].to_vec(),
            n => bail!("poses has {n} numbers, expected 72 (or 69)"),
        };
        Ok(p.chunks(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
            .collect())
    }

    /// The shape coefficients (empty when the file has none).
    pub fn betas(&self) -> Vec<f64> {
        self.shapes.first().cloned().unwrap_or_default()
    }

    fn check_finite(&self) -> Result<()> {
        for (name, v) in [
            ("Rh", &self.rh),
            ("Th", &self.th),
            ("poses", &self.poses),
            ("shapes", &self.shapes),
        ] {
            ensure!(
                v.iter().flatten().all(|x| x.is_finite()),
                "{name} holds NaN or infinity"
            );
        }
        Ok(())
    }
}

/// The frame files of an EasyMocap output folder, sorted by name.
pub fn frame_files(dir: &Path) -> std::result::Result<Vec<PathBuf>, crate::error::FileError> {
    frame_files_with(dir, &["json"])
}

/// The files of `dir` with one of `extensions`, sorted by name.
pub fn frame_files_with(
    dir: &Path,
    extensions: &[&str],
) -> std::result::Result<Vec<PathBuf>, crate::error::FileError> {
    let rd = std::fs::read_dir(dir).map_err(|e| crate::error::FileError::unreadable(dir, e))?;
    let mut files: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| extensions.contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(crate::error::unsuitable(
            dir,
            format!("no frame files ({})", extensions.join(", ")),
        ));
    }
    Ok(files)
}

/// A person of an EasyMocap frame file (a JSON list of people with an `id`).
trait Person: serde::de::DeserializeOwned {
    fn id(&self) -> i64;
}

/// Person `id` (or the first when `None`) of the frame file `path`; `layout` describes the
/// file (e.g. `smpl file ([{id, ...}])`) in the error when it does not parse.
fn read_person<T: Person>(path: &Path, id: Option<i64>, layout: &str) -> Result<T> {
    let people: Vec<T> = serde_json::from_str(&crate::error::read_text(path)?)
        .with_context(|| format!("not an EasyMocap {layout}"))?;
    let person = match id {
        Some(id) => people.into_iter().find(|k| k.id() == id),
        None => people.into_iter().next(),
    };
    match person {
        Some(k) => Ok(k),
        None => bail!(
            "no person{}",
            id.map(|i| format!(" with id {i}")).unwrap_or_default()
        ),
    }
}

/// The person `id` (or the first person when `None`) of an `smpl/%06d.json` file.
pub fn read_smpl(
    path: &Path,
    id: Option<i64>,
) -> std::result::Result<SmplParams, crate::error::FileError> {
    read_smpl_inner(path, id).map_err(|e| crate::error::FileError::malformed(path, e))
}

fn read_smpl_inner(path: &Path, id: Option<i64>) -> Result<SmplParams> {
    let s: SmplParams = read_person(path, id, "smpl file ([{id, Rh, Th, poses, shapes}])")?;
    s.check_finite()?;
    s.pose24()?;
    s.rh()?;
    s.th()?;
    Ok(s)
}

/// Write one frame's SMPL parameters (for synthetic sequences), atomically.
pub fn write_smpl(path: &Path, people: &[SmplParams]) -> Result<()> {
    crate::util::write_atomic(path, serde_json::to_string(people)?.as_bytes())
}

#[derive(Deserialize, Serialize)]
struct Keypoints {
    id: i64,
    keypoints3d: Vec<Vec<f64>>,
}

/// The 3D keypoints of person `id` (or the first) in a `keypoints3d/%06d.json` file: joints
/// with confidence 0 (or non-finite coordinates) are `None`.
pub fn read_keypoints3d(
    path: &Path,
    id: Option<i64>,
) -> std::result::Result<Vec<Option<Point3<f64>>>, crate::error::FileError> {
    read_keypoints3d_inner(path, id).map_err(|e| crate::error::FileError::malformed(path, e))
}

fn read_keypoints3d_inner(path: &Path, id: Option<i64>) -> Result<Vec<Option<Point3<f64>>>> {
    let k: Keypoints = read_person(path, id, "keypoints3d file ([{id, keypoints3d}])")?;
    k.keypoints3d
        .iter()
        .enumerate()
        .map(|(j, r)| {
            ensure!(
                r.len() >= 3,
                "keypoint {j} has {} numbers, expected 4",
                r.len()
            );
            let conf = r.get(3).copied().unwrap_or(1.0);
            let ok = conf > 0.0 && r[..3].iter().all(|x| x.is_finite());
            Ok(ok.then(|| Point3::new(r[0], r[1], r[2])))
        })
        .collect()
}

/// Write one frame's keypoints (confidence 1, or 0 for `None`), atomically.
pub fn write_keypoints3d(path: &Path, id: i64, joints: &[Option<Point3<f64>>]) -> Result<()> {
    let k = Keypoints {
        id,
        keypoints3d: joints
            .iter()
            .map(|j| match j {
                Some(p) => vec![p.x, p.y, p.z, 1.0],
                None => vec![0.0, 0.0, 0.0, 0.0],
            })
            .collect(),
    };
    crate::util::write_atomic(path, serde_json::to_string(&[k])?.as_bytes())
}

#[derive(Deserialize, Serialize)]
struct Vertices {
    id: i64,
    vertices: Vec<Vec<f64>>,
}

/// The world-frame vertices of person `id` (or the first) in an EasyMocap `vertices/%06d.json`
/// file (`[{"id", "vertices": V x 3}]`).
pub fn read_vertices(
    path: &Path,
    id: Option<i64>,
) -> std::result::Result<Vec<Point3<f64>>, crate::error::FileError> {
    read_vertices_inner(path, id).map_err(|e| crate::error::FileError::malformed(path, e))
}

fn read_vertices_inner(path: &Path, id: Option<i64>) -> Result<Vec<Point3<f64>>> {
    let k: Vertices = read_person(path, id, "vertices file ([{id, vertices}])")?;
    k.vertices
        .iter()
        .enumerate()
        .map(|(j, r)| {
            ensure!(
                r.len() == 3 && r.iter().all(|x| x.is_finite()),
                "vertex {j} is not 3 finite numbers"
            );
            Ok(Point3::new(r[0], r[1], r[2]))
        })
        .collect()
}

/// Write one frame's vertices, atomically.
pub fn write_vertices(path: &Path, id: i64, vertices: &[Point3<f64>]) -> Result<()> {
    let v = Vertices {
        id,
        vertices: vertices.iter().map(|p| vec![p.x, p.y, p.z]).collect(),
    };
    crate::util::write_atomic(path, serde_json::to_string(&[v])?.as_bytes())
}

impl Person for SmplParams {
    fn id(&self) -> i64 {
        self.id
    }
}

impl Person for Keypoints {
    fn id(&self) -> i64 {
        self.id
    }
}

impl Person for Vertices {
    fn id(&self) -> i64 {
        self.id
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// EasyMocap's nested `[[x, y, z]]` and the flat `[x, y, z]` other scripts write give the
    /// same parameters.
    #[test]
    fn nested_and_flat_vectors_read_the_same() {
        let pose: Vec<String> = (0..72).map(|i| format!("{}", i as f64 * 0.01)).collect();
        let pose = pose.join(", ");
        let nested = format!(
            r#"{{"id": 0, "Rh": [[0.1, 0.2, 0.3]], "Th": [[1.0, 2.0, 3.0]], "poses": [[{pose}]], "shapes": [[0.5, -0.5]]}}"#
        );
        let flat = format!(
            r#"{{"id": 0, "Rh": [0.1, 0.2, 0.3], "Th": [1.0, 2.0, 3.0], "poses": [{pose}], "shapes": [0.5, -0.5]}}"#
        );
        let a: SmplParams = serde_json::from_str(&nested).unwrap();
        let b: SmplParams = serde_json::from_str(&flat).unwrap();
        assert_eq!(a, b);
        assert_eq!(b.th().unwrap(), Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(b.pose24().unwrap().len(), 24);
        assert_eq!(b.betas(), vec![0.5, -0.5]);
        let bad = flat.replace(r#""Th": [1.0, 2.0, 3.0]"#, r#""Th": "x""#);
        assert!(serde_json::from_str::<SmplParams>(&bad).is_err());
    }
}
