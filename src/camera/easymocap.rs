//! EasyMocap / OpenCV FileStorage camera files: `intri.yml` (`names`, `K_<cam>`,
//! `dist_<cam>`, optional `H_<cam>`/`W_<cam>`) and `extri.yml` (`names`, `R_<cam>` Rodrigues
//! 3x1, `Rot_<cam>` 3x3, `T_<cam>` 3x1 metres, `x_cam = R x_world + T`).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result, bail, ensure};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde_yaml_ng::Value;

use super::Pinhole;
use crate::error::FileError;

/// One camera of a calibrated rig.
#[derive(Debug, Clone, PartialEq)]
pub struct RigCamera {
    /// The camera's name in the rig files (EasyMocap's `names`).
    pub name: String,
    /// Intrinsics; width and height are 0 when the file does not give them.
    pub camera: Pinhole,
    /// `x_cam = T_camera_from_world · x_world`, metres.
    pub t_camera_from_world: Isometry3<f64>,
}

/// A matrix of an OpenCV FileStorage node (`rows`, `cols`, `dt`, `data`).
fn matrix(doc: &BTreeMap<String, Value>, key: &str) -> Result<(usize, usize, Vec<f64>)> {
    let v = doc.get(key).with_context(|| format!("missing '{key}'"))?;
    let v = match v {
        Value::Tagged(t) => &t.value,
        other => other,
    };
    let get = |k: &str| v.get(k).with_context(|| format!("'{key}' has no '{k}'"));
    let rows = get("rows")?
        .as_u64()
        .with_context(|| format!("'{key}': rows is not an integer"))? as usize;
    let cols = get("cols")?
        .as_u64()
        .with_context(|| format!("'{key}': cols is not an integer"))? as usize;
    let dt = get("dt")?.as_str().unwrap_or("");
    ensure!(
        dt == "d" || dt == "f",
        "'{key}': element type '{dt}' is not d or f"
    );
    let data: Vec<f64> = get("data")?
        .as_sequence()
        .with_context(|| format!("'{key}': data is not a list"))?
        .iter()
        .map(|x| match x {
            Value::String(s) if s == ".nan" || s == ".inf" || s == "-.inf" => Some(f64::NAN),
            other => other.as_f64(),
        })
        .collect::<Option<_>>()
        .with_context(|| format!("'{key}': data holds something that is not a number"))?;
    ensure!(
        rows.checked_mul(cols) == Some(data.len()),
        "'{key}': {} values for a {rows}x{cols} matrix",
        data.len()
    );
    ensure!(
        data.iter().all(|x| x.is_finite()),
        "'{key}' contains a non-finite number"
    );
    Ok((rows, cols, data))
}

fn parse_doc(path: &Path) -> std::result::Result<BTreeMap<String, Value>, FileError> {
    let text = crate::error::read_text(path)?;
    // `%YAML:1.0` is not a valid YAML directive; drop directive lines.
    let body: String = text
        .lines()
        .filter(|l| !l.starts_with('%'))
        .map(|l| format!("{l}\n"))
        .collect();
    serde_yaml_ng::from_str(&body)
        .map_err(|e| FileError::invalid(path, "not an OpenCV FileStorage YAML file", e))
}

fn names(doc: &BTreeMap<String, Value>) -> Result<Vec<String>> {
    let seq = doc
        .get("names")
        .and_then(|v| v.as_sequence())
        .context("missing the 'names' list")?;
    seq.iter()
        .map(|v| match v {
            Value::String(s) => Ok(s.clone()),
            Value::Number(n) => Ok(n.to_string()),
            _ => bail!("'names' holds something that is not a name"),
        })
        .collect()
}

/// Camera `name`'s intrinsics in an `intri.yml` document.
fn rig_intrinsics(di: &BTreeMap<String, Value>, name: &str) -> Result<Pinhole> {
    let (r, c, k) = matrix(di, &format!("K_{name}"))?;
    ensure!(r == 3 && c == 3, "K is {r}x{c}, not 3x3");
    let (_, _, d) = matrix(di, &format!("dist_{name}"))?;
    ensure!(
        d.len() <= 5 && d.len() >= 4,
        "dist has {} values; hmdkit reads k1 k2 p1 p2 [k3]",
        d.len()
    );
    // An absent or unreadable size is 0 (taken from the images); one beyond u32 too.
    let dim = |k: &str| {
        di.get(&format!("{k}_{name}"))
            .and_then(|v| v.as_u64())
            .and_then(|v| u32::try_from(v).ok())
            .unwrap_or(0)
    };
    let mut dist = [0.0; 5];
    dist[..d.len()].copy_from_slice(&d);
    Pinhole::new(dim("W"), dim("H"), [k[0], k[4]], [k[2], k[5]], dist)
}

/// Camera `name`'s pose in an `extri.yml` document (`Rot` if present, else `R`).
fn rig_pose(de: &BTreeMap<String, Value>, name: &str) -> Result<Isometry3<f64>> {
    let rot = if de.contains_key(&format!("Rot_{name}")) {
        let (r, c, m) = matrix(de, &format!("Rot_{name}"))?;
        ensure!(r == 3 && c == 3, "Rot is {r}x{c}, not 3x3");
        let m = Matrix3::from_row_slice(&m);
        ensure!(
            (m.transpose() * m - Matrix3::identity()).norm() < 1e-4,
            "Rot is not a rotation"
        );
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&m))
    } else {
        let (_, _, w) = matrix(de, &format!("R_{name}"))?;
        ensure!(w.len() == 3, "R must be a 3x1 Rodrigues vector");
        UnitQuaternion::from_scaled_axis(Vector3::new(w[0], w[1], w[2]))
    };
    let (_, _, t) = matrix(de, &format!("T_{name}"))?;
    ensure!(t.len() == 3, "T must be 3x1");
    Ok(Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        rot,
    ))
}

/// Read a rig from `intri.yml` and `extri.yml`. Each error names the file at fault (both
/// when their camera lists differ) and, inside a file, the camera and the key.
pub fn read_rig(intri: &Path, extri: &Path) -> std::result::Result<Vec<RigCamera>, FileError> {
    let di = parse_doc(intri)?;
    let de = parse_doc(extri)?;
    let ni = names(&di).map_err(|e| FileError::malformed(intri, e))?;
    let ne = names(&de).map_err(|e| FileError::malformed(extri, e))?;
    if ni != ne {
        let only_i: Vec<_> = ni.iter().filter(|n| !ne.contains(n)).collect();
        let only_e: Vec<_> = ne.iter().filter(|n| !ni.contains(n)).collect();
        return Err(FileError::Inconsistent {
            path: intri.to_path_buf(),
            other: extri.to_path_buf(),
            what: format!(
                "camera names differ: only in intri {only_i:?}, only in extri {only_e:?}{}",
                if only_i.is_empty() && only_e.is_empty() {
                    " (same names, different order)"
                } else {
                    ""
                }
            ),
        });
    }
    let mut out = Vec::new();
    for name in &ni {
        let camera = rig_intrinsics(&di, name)
            .map_err(|e| FileError::invalid(intri, format!("camera '{name}'"), e))?;
        let t_camera_from_world = rig_pose(&de, name)
            .map_err(|e| FileError::invalid(extri, format!("camera '{name}'"), e))?;
        out.push(RigCamera {
            name: name.clone(),
            camera,
            t_camera_from_world,
        });
    }
    Ok(out)
}

fn write_matrix(s: &mut String, key: &str, rows: usize, cols: usize, data: &[f64]) {
    let vals: Vec<String> = data.iter().map(|x| format!("{x:?}")).collect();
    let _ = write!(
        s,
        "{key}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [ {} ]\n",
        vals.join(", ")
    );
}

fn header(s: &mut String, cams: &[RigCamera]) {
    s.push_str("%YAML:1.0\n---\nnames:\n");
    for c in cams {
        let _ = writeln!(s, "   - \"{}\"", c.name);
    }
}

/// `intri.yml` text.
pub fn format_intri(cams: &[RigCamera]) -> String {
    let mut s = String::new();
    header(&mut s, cams);
    for c in cams {
        let p = &c.camera;
        write_matrix(
            &mut s,
            &format!("K_{}", c.name),
            3,
            3,
            &[
                p.focal[0],
                0.0,
                p.principal[0],
                0.0,
                p.focal[1],
                p.principal[1],
                0.0,
                0.0,
                1.0,
            ],
        );
        write_matrix(&mut s, &format!("dist_{}", c.name), 1, 5, &p.dist);
        if p.width > 0 && p.height > 0 {
            let _ = writeln!(s, "H_{}: {}\nW_{}: {}", c.name, p.height, c.name, p.width);
        }
    }
    s
}

/// `extri.yml` text.
pub fn format_extri(cams: &[RigCamera]) -> String {
    let mut s = String::new();
    header(&mut s, cams);
    for c in cams {
        let t = &c.t_camera_from_world;
        let w = t.rotation.scaled_axis();
        let r = t.rotation.to_rotation_matrix();
        let rm: Vec<f64> = (0..3)
            .flat_map(|i| (0..3).map(move |j| (i, j)))
            .map(|(i, j)| r[(i, j)])
            .collect();
        write_matrix(&mut s, &format!("R_{}", c.name), 3, 1, &[w.x, w.y, w.z]);
        write_matrix(&mut s, &format!("Rot_{}", c.name), 3, 3, &rm);
        let v = t.translation.vector;
        write_matrix(&mut s, &format!("T_{}", c.name), 3, 1, &[v.x, v.y, v.z]);
    }
    s
}

/// Write `intri.yml` and `extri.yml` atomically.
pub fn write_rig(intri: &Path, extri: &Path, cams: &[RigCamera]) -> Result<()> {
    for c in cams {
        ensure!(
            !c.name.is_empty()
                && c.name
                    .chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || ch == '_'),
            "camera name '{}' must be letters, digits or _",
            c.name
        );
    }
    crate::util::write_atomic(intri, format_intri(cams).as_bytes())?;
    crate::util::write_atomic(extri, format_extri(cams).as_bytes())
}
