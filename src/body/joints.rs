//! World joints from files other than EasyMocap's: BVH (forward kinematics; Captury exports
//! y-up millimetres), CSV (`frame, x0, y0, z0, x1, ...`) and NPY (`frames x joints x 3`), and
//! mapping files from a source skeleton to the 16 joints.

use std::path::Path;

use anyhow::{Context, Result, bail, ensure};
use nalgebra::{Point3, Rotation3, Vector3};

use super::skeleton::{JOINTS, Mapping, Source};

/// Joint positions of every frame of a source skeleton; `None` marks a missing joint.
#[derive(Debug, Clone, PartialEq)]
pub struct JointTable {
    /// Joint names, in the file's order.
    pub names: Vec<String>,
    /// Per frame, each joint's position (`None` where missing), file units.
    pub frames: Vec<Vec<Option<Point3<f64>>>>,
}

/// How file coordinates become world coordinates: multiply by `scale` (0.001 for mm), then,
/// for a y-up file, turn y up into z up (`(x, y, z) -> (x, -z, y)`).
#[derive(Debug, Clone, Copy)]
pub struct Units {
    /// Factor from file units to metres (0.001 for millimetres).
    pub scale: f64,
    /// Whether the file's up axis is y (BVH, Unity) rather than z.
    pub y_up: bool,
}

impl Units {
    /// A file point in world coordinates (metres, z up).
    pub fn apply(&self, p: Point3<f64>) -> Point3<f64> {
        let p = p * self.scale;
        if self.y_up {
            Point3::new(p.x, -p.z, p.y)
        } else {
            p
        }
    }
}

impl JointTable {
    fn with_units(mut self, u: Units) -> Self {
        for f in &mut self.frames {
            for j in f.iter_mut().flatten() {
                *j = u.apply(*j);
            }
        }
        self
    }
}

/// Read joints by extension: `.bvh`, `.csv` or `.npy`.
pub fn read_joints(
    path: &Path,
    units: Units,
) -> std::result::Result<JointTable, crate::error::FileError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    let t = match ext.as_str() {
        "bvh" => read_bvh(path)?,
        "csv" => read_csv(path)?,
        "npy" => read_npy(path)?,
        _ => {
            return Err(crate::error::FileError::UnknownType {
                path: path.to_path_buf(),
                what: "joints",
                hint: "joints are read from .bvh, .csv or .npy files",
            });
        }
    };
    Ok(t.with_units(units))
}

/// CSV: a header `frame,<name>_x,<name>_y,<name>_z,...`, then one row per frame; empty or
/// NaN cells mark a missing joint.
pub fn read_csv(path: &Path) -> std::result::Result<JointTable, crate::error::FileError> {
    read_csv_inner(path).map_err(|e| crate::error::FileError::malformed(path, e))
}

fn read_csv_inner(path: &Path) -> Result<JointTable> {
    let rows = crate::util::csv::read_rows(path)?;
    let mut rows = rows.iter();
    let header = rows.next().map(|r| r.cells.as_slice()).unwrap_or_default();
    ensure!(
        header.len() >= 4 && (header.len() - 1).is_multiple_of(3),
        "the header must be frame, then x, y, z columns per joint"
    );
    let names: Vec<String> = header[1..]
        .chunks(3)
        .map(|c| c[0].trim_end_matches("_x").to_string())
        .collect();
    let mut frames = Vec::new();
    for row in rows {
        let cells = &row.cells;
        ensure!(
            cells.len() == header.len(),
            "line {} has {} cells, the header {}",
            row.line,
            cells.len(),
            header.len()
        );
        let mut joints = Vec::with_capacity(names.len());
        for c in cells[1..].chunks(3) {
            let v: Vec<Option<f64>> = c
                .iter()
                .map(|s| s.parse::<f64>().ok().filter(|x| x.is_finite()))
                .collect();
            joints.push(match (v[0], v[1], v[2]) {
                (Some(x), Some(y), Some(z)) => Some(Point3::new(x, y, z)),
                _ => None,
            });
        }
        frames.push(joints);
    }
    Ok(JointTable { names, frames })
}

/// NPY: `frames x joints x 3` (any float dtype); NaN marks a missing joint. Joints are named
/// by index.
pub fn read_npy(path: &Path) -> std::result::Result<JointTable, crate::error::FileError> {
    read_npy_inner(path).map_err(|e| crate::error::FileError::malformed(path, e))
}

fn read_npy_inner(path: &Path) -> Result<JointTable> {
    let bytes = crate::error::read_bytes(path)?;
    let f = npyz::NpyFile::new(&bytes[..]).context("not a .npy file")?;
    let shape: Vec<usize> = f.shape().iter().map(|s| *s as usize).collect();
    ensure!(
        shape.len() == 3 && shape[2] == 3,
        "shape {shape:?}, expected (frames, joints, 3)"
    );
    ensure!(
        f.order() == npyz::Order::C,
        "Fortran-ordered arrays are not supported here"
    );
    let data: Vec<f64> = match f.into_vec::<f64>() {
        Ok(v) => v,
        Err(_) => npyz::NpyFile::new(&bytes[..])?
            .into_vec::<f32>()
            .context("not a float array")?
            .into_iter()
            .map(f64::from)
            .collect(),
    };
    let frames = data
        .chunks(shape[1] * 3)
        .map(|f| {
            f.chunks(3)
                .map(|c| {
                    c.iter()
                        .all(|x| x.is_finite())
                        .then(|| Point3::new(c[0], c[1], c[2]))
                })
                .collect()
        })
        .collect();
    Ok(JointTable {
        names: (0..shape[1]).map(|i| i.to_string()).collect(),
        frames,
    })
}

struct BvhJoint {
    name: String,
    parent: Option<usize>,
    offset: Vector3<f64>,
    channels: Vec<String>,
}

/// BVH: the hierarchy, then forward kinematics of every frame (rotation channels in degrees,
/// applied in the listed order). End sites are joints named `<parent>_end`.
pub fn read_bvh(path: &Path) -> std::result::Result<JointTable, crate::error::FileError> {
    read_bvh_inner(path).map_err(|e| crate::error::FileError::malformed(path, e))
}

fn read_bvh_inner(path: &Path) -> Result<JointTable> {
    let text = crate::error::read_text(path)?;
    let mut tok = text.split_whitespace().peekable();
    let mut joints: Vec<BvhJoint> = Vec::new();
    let mut stack: Vec<usize> = Vec::new();
    let mut pending: Option<(String, Option<usize>)> = None;
    let num = |s: Option<&str>| -> Result<f64> {
        s.and_then(|s| s.parse::<f64>().ok())
            .context("a number was expected in the hierarchy")
    };
    ensure!(
        tok.next() == Some("HIERARCHY"),
        "not a BVH file (no HIERARCHY)"
    );
    loop {
        let Some(t) = tok.next() else {
            bail!("the file ends inside the hierarchy");
        };
        match t {
            "ROOT" | "JOINT" => {
                let name = tok.next().context("a joint without a name")?;
                pending = Some((name.to_string(), stack.last().copied()));
            }
            "End" => {
                tok.next(); // "Site"
                let parent = stack.last().copied();
                let name = format!(
                    "{}_end",
                    parent.map(|i| joints[i].name.as_str()).unwrap_or("root")
                );
                pending = Some((name, parent));
            }
            "{" => {
                let (name, parent) = pending.take().context("'{' without a joint")?;
                joints.push(BvhJoint {
                    name,
                    parent,
                    offset: Vector3::zeros(),
                    channels: Vec::new(),
                });
                stack.push(joints.len() - 1);
            }
            "}" => {
                stack.pop().context("unbalanced '}'")?;
            }
            "OFFSET" => {
                let j = *stack.last().context("OFFSET outside a joint")?;
                joints[j].offset =
                    Vector3::new(num(tok.next())?, num(tok.next())?, num(tok.next())?);
            }
            "CHANNELS" => {
                let j = *stack.last().context("CHANNELS outside a joint")?;
                let n = num(tok.next())? as usize;
                for _ in 0..n {
                    let c = tok.next().context("too few channel names")?;
                    joints[j].channels.push(c.to_ascii_lowercase());
                }
            }
            "MOTION" => break,
            other => bail!("unexpected '{other}' in the hierarchy"),
        }
    }
    ensure!(
        stack.is_empty() && !joints.is_empty(),
        "unbalanced hierarchy"
    );
    ensure!(
        tok.next() == Some("Frames:"),
        "'Frames:' expected after MOTION"
    );
    let n = num(tok.next())? as usize;
    ensure!(
        tok.next() == Some("Frame") && tok.next() == Some("Time:"),
        "'Frame Time:' expected"
    );
    num(tok.next())?;
    let per_frame: usize = joints.iter().map(|j| j.channels.len()).sum();
    let values: Vec<f64> = tok
        .map(|s| {
            s.parse::<f64>()
                .with_context(|| format!("motion value {s:?} is not a number"))
        })
        .collect::<Result<_>>()?;
    ensure!(
        n.checked_mul(per_frame)
            .is_some_and(|need| values.len() >= need),
        "{n} frames of {per_frame} channels need {n} x {per_frame} values, the file has {}",
        values.len()
    );
    let mut frames = Vec::with_capacity(n);
    for f in 0..n {
        let mut at = f * per_frame;
        let mut world: Vec<(Rotation3<f64>, Vector3<f64>)> = Vec::with_capacity(joints.len());
        for j in &joints {
            let mut t = j.offset;
            let mut r = Rotation3::identity();
            for c in &j.channels {
                let v = values[at];
                at += 1;
                match c.as_str() {
                    "xposition" => t.x += v,
                    "yposition" => t.y += v,
                    "zposition" => t.z += v,
                    "xrotation" => {
                        r *= Rotation3::from_axis_angle(&Vector3::x_axis(), v.to_radians())
                    }
                    "yrotation" => {
                        r *= Rotation3::from_axis_angle(&Vector3::y_axis(), v.to_radians())
                    }
                    "zrotation" => {
                        r *= Rotation3::from_axis_angle(&Vector3::z_axis(), v.to_radians())
                    }
                    other => bail!("unknown channel '{other}' of joint {}", j.name),
                }
            }
            world.push(match j.parent {
                None => (r, t),
                Some(q) => {
                    let (pr, pt) = world[q];
                    (pr * r, pt + pr * t)
                }
            });
        }
        frames.push(world.iter().map(|(_, t)| Some(Point3::from(*t))).collect());
    }
    Ok(JointTable {
        names: joints.into_iter().map(|j| j.name).collect(),
        frames,
    })
}

/// A mapping file (JSON): `{"head": "Head", "neck": "Neck", ..., "left_foot": ["LeftToe", 3]}`,
/// each of the 16 joints given as a source joint name or index, or a list (their mean).
pub fn load_mapping(
    path: &Path,
    names: &[String],
) -> std::result::Result<Mapping, crate::error::FileError> {
    load_mapping_inner(path, names).map_err(|e| crate::error::FileError::malformed(path, e))
}

fn load_mapping_inner(path: &Path, names: &[String]) -> Result<Mapping> {
    let v: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&crate::error::read_text(path)?)
            .context("not a JSON object of joint -> source joint(s)")?;
    let index = |x: &serde_json::Value| -> Result<usize> {
        match x {
            serde_json::Value::String(s) => names.iter().position(|n| n == s).with_context(|| {
                format!("no source joint named '{s}' (have: {})", names.join(", "))
            }),
            serde_json::Value::Number(n) => n
                .as_u64()
                .map(|i| i as usize)
                .filter(|i| *i < names.len())
                .with_context(|| format!("joint index {n} outside 0..{}", names.len())),
            other => bail!("{other} is neither a joint name nor an index"),
        }
    };
    for k in v.keys() {
        ensure!(
            JOINTS.contains(&k.as_str()),
            "'{k}' is not one of the 16 joints ({})",
            JOINTS.join(", ")
        );
    }
    let mut sources = Vec::with_capacity(16);
    for name in JOINTS {
        let x = v
            .get(name)
            .with_context(|| format!("joint '{name}' is not mapped"))?;
        sources.push(match x {
            serde_json::Value::Array(list) => {
                Source::Mean(list.iter().map(index).collect::<Result<_>>()?)
            }
            x => Source::Joint(index(x)?),
        });
    }
    Ok(Mapping {
        name: "mapping file",
        source_joints: names.len(),
        sources: sources
            .try_into()
            .map_err(|_| anyhow::anyhow!("16 joints"))?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const BVH: &str = "HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 100 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 50 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.01
10 900 20 0 0 0 0 0 0
10 900 20 0 0 90 90 0 0
";

    /// A frame count no file can hold (it overflowed the value count before) is an error.
    #[test]
    fn bvh_with_an_absurd_frame_count_is_an_error() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("big.bvh");
        std::fs::write(&p, BVH.replace("Frames: 2", "Frames: 1e30")).unwrap();
        let e = format!("{:#}", read_bvh(&p).unwrap_err());
        assert!(e.contains("frames of 9 channels"), "{e}");
    }

    #[test]
    fn bvh_forward_kinematics_units_and_axes() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.bvh");
        std::fs::write(&p, BVH).unwrap();
        let t = read_joints(
            &p,
            Units {
                scale: 0.001,
                y_up: true,
            },
        )
        .unwrap();
        assert_eq!(t.names, ["Hips", "Spine", "Spine_end"]);
        let close = |a: Point3<f64>, b: [f64; 3]| (a - Point3::from(b)).norm() < 1e-12;
        // Frame 0: straight up in y (mm), so up in z (m) after the axis change.
        assert!(close(t.frames[0][0].unwrap(), [0.01, -0.02, 0.9]));
        assert!(close(t.frames[0][2].unwrap(), [0.01, -0.02, 1.05]));
        // Frame 1: the root turned 90 deg about y, the spine 90 deg about z; against the
        // composition written out by hand.
        let r_root = Rotation3::from_axis_angle(&Vector3::y_axis(), 90f64.to_radians());
        let r_spine = Rotation3::from_axis_angle(&Vector3::z_axis(), 90f64.to_radians());
        let spine = Vector3::new(10.0, 900.0, 20.0) + r_root * Vector3::new(0.0, 100.0, 0.0);
        let end = spine + r_root * r_spine * Vector3::new(0.0, 50.0, 0.0);
        let u = Units {
            scale: 0.001,
            y_up: true,
        };
        assert!((t.frames[1][2].unwrap() - u.apply(Point3::from(end))).norm() < 1e-12);
    }

    #[test]
    fn csv_npy_and_mapping_files() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("j.csv");
        std::fs::write(
            &p,
            "frame,a_x,a_y,a_z,b_x,b_y,b_z\n0,1,2,3,4,5,6\n1,1,2,3,,,\n",
        )
        .unwrap();
        let t = read_csv(&p).unwrap();
        assert_eq!(t.names, ["a", "b"]);
        assert_eq!(t.frames[0][1], Some(Point3::new(4.0, 5.0, 6.0)));
        assert_eq!(t.frames[1][1], None);
        // As a spreadsheet or a mocap export writes it: byte-order mark, CRLF, quoted names
        // (one with a comma), a blank line; and a short row named by its line.
        let q = d.path().join("q.csv");
        std::fs::write(
            &q,
            "\u{feff}frame,\"a_x\",\"a_y\",\"a_z\",\"b, left_x\",b_y,b_z\r\n0,1,2,3,4,5,6\r\n\r\n1,1,2,3,,,\r\n",
        )
        .unwrap();
        let u = read_csv(&q).unwrap();
        assert_eq!(u.names, ["a", "b, left"]);
        assert_eq!(u.frames, t.frames);
        std::fs::write(&q, "frame,a_x,a_y,a_z\n0,1,2,3\n\n1,1,2\n").unwrap();
        let e = format!("{:#}", read_csv(&q).unwrap_err());
        assert!(e.contains("line 4 has 3 cells"), "{e}");
        let m = d.path().join("m.json");
        let mut obj = serde_json::Map::new();
        for (i, j) in JOINTS.iter().enumerate() {
            obj.insert(
                j.to_string(),
                if i == 0 {
                    serde_json::json!(["a", 1])
                } else {
                    serde_json::json!("a")
                },
            );
        }
        std::fs::write(&m, serde_json::Value::Object(obj.clone()).to_string()).unwrap();
        let map = load_mapping(&m, &t.names).unwrap();
        let out = map.apply(&t.frames[0]).unwrap();
        assert_eq!(out[0], Some(Point3::new(2.5, 3.5, 4.5)));
        assert_eq!(map.apply(&t.frames[1]).unwrap()[0], None);
        obj.insert("head".into(), serde_json::json!("nose"));
        std::fs::write(&m, serde_json::Value::Object(obj).to_string()).unwrap();
        let e = format!("{:#}", load_mapping(&m, &t.names).unwrap_err());
        assert!(e.contains("no source joint named 'nose'"), "{e}");
    }
}
