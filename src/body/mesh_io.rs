//! Vertex positions of mesh files, for vertex sequences given one mesh per frame: OBJ (`v`
//! lines) and PLY (ASCII or binary little/big endian; the `x y z` properties of the `vertex`
//! element). Faces are not read: the model file gives them.

use std::path::Path;

use anyhow::{Context, Result, bail, ensure};
use nalgebra::Point3;

/// Vertices of an `.obj` or `.ply` file, in file order.
pub fn read_mesh_vertices(path: &Path) -> Result<Vec<Point3<f64>>> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    let bytes = crate::error::read_bytes(path)?;
    let v = match ext.as_str() {
        "obj" => obj(&bytes),
        "ply" => ply(&bytes),
        e => bail!("not a mesh file (.obj or .ply), .{e}"),
    }
    .with_context(|| path.display().to_string())?;
    ensure!(
        v.iter().all(|p| p.coords.iter().all(|x| x.is_finite())),
        "{}: a vertex holds NaN or infinity",
        path.display()
    );
    Ok(v)
}

fn obj(bytes: &[u8]) -> Result<Vec<Point3<f64>>> {
    let text = std::str::from_utf8(bytes).context("not UTF-8 text")?;
    let mut out = Vec::new();
    for (i, l) in text.lines().enumerate() {
        let mut t = l.split_whitespace();
        if t.next() != Some("v") {
            continue;
        }
        let c: Vec<f64> = t
            .take(3)
            .map(|s| s.parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .with_context(|| format!("line {}: a vertex needs 3 numbers", i + 1))?;
        ensure!(c.len() == 3, "line {}: a vertex needs 3 numbers", i + 1);
        out.push(Point3::new(c[0], c[1], c[2]));
    }
    ensure!(!out.is_empty(), "no vertices");
    Ok(out)
}

fn ply(bytes: &[u8]) -> Result<Vec<Point3<f64>>> {
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .context("no end_header")?;
    let header = std::str::from_utf8(&bytes[..end]).context("the header is not text")?;
    let body = &bytes[end + 11..];
    let mut lines = header.lines();
    ensure!(lines.next() == Some("ply"), "not a PLY file");
    let (mut format, mut count, mut props, mut in_vertex, mut seen_vertex) =
        (String::new(), 0usize, Vec::<String>::new(), false, false);
    for l in lines {
        let t: Vec<&str> = l.split_whitespace().collect();
        match t.as_slice() {
            ["format", f, ..] => format = f.to_string(),
            ["element", name, n] => {
                ensure!(
                    !seen_vertex || in_vertex || *name != "vertex",
                    "two vertex elements"
                );
                in_vertex = *name == "vertex";
                if in_vertex {
                    ensure!(!seen_vertex, "the vertex element must come first");
                    count = n.parse().context("a bad vertex count")?;
                    seen_vertex = true;
                } else if !seen_vertex {
                    bail!("the vertex element must come first");
                }
            }
            ["property", "list", ..] if in_vertex => bail!("list properties in the vertex element"),
            ["property", ty, name] if in_vertex => props.push(format!("{ty} {name}")),
            _ => {}
        }
    }
    let names: Vec<&str> = props
        .iter()
        .map(|p| p.split(' ').nth(1).unwrap_or(""))
        .collect();
    let idx = |n: &str| {
        names
            .iter()
            .position(|x| *x == n)
            .with_context(|| format!("no vertex property {n}"))
    };
    let (ix, iy, iz) = (idx("x")?, idx("y")?, idx("z")?);
    let size = |ty: &str| -> Result<usize> {
        Ok(match ty {
            "char" | "uchar" | "int8" | "uint8" => 1,
            "short" | "ushort" | "int16" | "uint16" => 2,
            "int" | "uint" | "float" | "int32" | "uint32" | "float32" => 4,
            "double" | "float64" => 8,
            t => bail!("unknown property type {t}"),
        })
    };
    // The declared count is the file's word: reserve no more than its bytes can hold.
    let mut out = Vec::with_capacity(count.min(body.len()));
    match format.as_str() {
        "ascii" => {
            let text = std::str::from_utf8(body).context("the body is not text")?;
            let mut rows = text.lines().filter(|l| !l.trim().is_empty());
            for i in 0..count {
                let r: Vec<f64> = rows
                    .next()
                    .with_context(|| format!("{count} vertices declared, {i} found"))?
                    .split_whitespace()
                    .map(|s| s.parse::<f64>())
                    .collect::<std::result::Result<_, _>>()
                    .with_context(|| format!("vertex {i}: not numbers"))?;
                ensure!(
                    r.len() >= props.len(),
                    "vertex {i}: {} values, {} properties",
                    r.len(),
                    props.len()
                );
                out.push(Point3::new(r[ix], r[iy], r[iz]));
            }
        }
        f @ ("binary_little_endian" | "binary_big_endian") => {
            let le = f == "binary_little_endian";
            let types: Vec<&str> = props
                .iter()
                .map(|p| p.split(' ').next().unwrap_or(""))
                .collect();
            let sizes: Vec<usize> = types.iter().map(|t| size(t)).collect::<Result<_>>()?;
            let stride: usize = sizes.iter().sum();
            ensure!(
                count.checked_mul(stride).is_some_and(|n| body.len() >= n),
                "{count} vertices declared, the file is truncated"
            );
            let read = |at: usize, k: usize| -> f64 {
                let off: usize = sizes[..k].iter().sum();
                let b = &body[at * stride + off..][..sizes[k]];
                macro_rules! num {
                    ($t:ty) => {{
                        let a: [u8; std::mem::size_of::<$t>()] = b.try_into().expect("size");
                        (if le {
                            <$t>::from_le_bytes(a)
                        } else {
                            <$t>::from_be_bytes(a)
                        }) as f64
                    }};
                }
                match types[k] {
                    "float" | "float32" => num!(f32),
                    "double" | "float64" => num!(f64),
                    "int" | "int32" => num!(i32),
                    "uint" | "uint32" => num!(u32),
                    "short" | "int16" => num!(i16),
                    "ushort" | "uint16" => num!(u16),
                    "char" | "int8" => num!(i8),
                    _ => num!(u8),
                }
            };
            for i in 0..count {
                out.push(Point3::new(read(i, ix), read(i, iy), read(i, iz)));
            }
        }
        f => bail!("unknown PLY format {f:?}"),
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A vertex count no file can hold: an error, not an allocation of exabytes.
    #[test]
    fn ply_with_an_absurd_vertex_count_is_an_error() {
        let d = tempfile::tempdir().unwrap();
        for (f, body) in [
            ("ascii", &b"1 2 3\n"[..]),
            ("binary_little_endian", &[0u8; 24][..]),
        ] {
            let p = d.path().join(format!("{f}.ply"));
            let mut b = format!(
                "ply\nformat {f} 1.0\nelement vertex 18446744073709551615\nproperty double x\nproperty double y\nproperty double z\nend_header\n"
            )
            .into_bytes();
            b.extend_from_slice(body);
            std::fs::write(&p, b).unwrap();
            let e = read_mesh_vertices(&p).unwrap_err();
            assert!(format!("{e:#}").contains("vertices declared"), "{e:#}");
        }
    }

    #[test]
    fn obj_and_ply_in_three_encodings() {
        let d = tempfile::tempdir().unwrap();
        let pts: [[f64; 3]; 2] = [[0.5, -1.25, 2.0], [3.0, 4.5, -6.0]];
        let obj = d.path().join("a.obj");
        std::fs::write(
            &obj,
            "# comment\nv 0.5 -1.25 2\nvn 0 0 1\nv 3 4.5 -6\nf 1 2 2\n",
        )
        .unwrap();
        let header = |f: &str| {
            format!(
                "ply\nformat {f} 1.0\nelement vertex 2\nproperty float nx\nproperty double x\nproperty double y\nproperty double z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
            )
        };
        let ascii = d.path().join("b.ply");
        std::fs::write(&ascii, header("ascii") + "9 0.5 -1.25 2\n9 3 4.5 -6\n").unwrap();
        let (le, be) = (d.path().join("c.ply"), d.path().join("e.ply"));
        let mut bl = header("binary_little_endian").into_bytes();
        let mut bb = header("binary_big_endian").into_bytes();
        for p in pts {
            bl.extend(9f32.to_le_bytes());
            bb.extend(9f32.to_be_bytes());
            for x in p {
                bl.extend(x.to_le_bytes());
                bb.extend(x.to_be_bytes());
            }
        }
        std::fs::write(&le, bl).unwrap();
        std::fs::write(&be, bb).unwrap();
        for p in [&obj, &ascii, &le, &be] {
            let v = read_mesh_vertices(p).unwrap();
            assert_eq!(v.len(), 2, "{}", p.display());
            for (a, b) in v.iter().zip(pts) {
                assert_eq!(a, &Point3::from(b), "{}", p.display());
            }
        }
        std::fs::write(&le, &header("binary_little_endian").into_bytes()[..]).unwrap();
        let e = format!("{:#}", read_mesh_vertices(&le).unwrap_err());
        assert!(e.contains("c.ply") && e.contains("truncated"), "{e}");
    }
}
