//! Vertex positions of mesh files, for vertex sequences given one mesh per frame: OBJ (`v`
//! lines) and PLY (ASCII or binary little/big endian, read by `ply-rs-bw`; the `x y z`
//! properties of the `vertex` element). Faces are not used: the model file gives them.

use std::path::Path;

use anyhow::{Context, Result, bail, ensure};

use crate::error::FileError;
use nalgebra::Point3;

/// Vertices of an `.obj` or `.ply` file, in file order.
pub fn read_mesh_vertices(path: &Path) -> Result<Vec<Point3<f64>>, FileError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    let parse: fn(&[u8]) -> Result<Vec<Point3<f64>>> = match ext.as_str() {
        "obj" => obj,
        "ply" => ply,
        _ => {
            return Err(FileError::UnknownType {
                path: path.to_path_buf(),
                what: "mesh",
                hint: "not a mesh file (.obj or .ply)",
            });
        }
    };
    let bytes = crate::error::read_bytes(path)?;
    let v = parse(&bytes).map_err(|e| FileError::malformed(path, e))?;
    if !v.iter().all(|p| p.coords.iter().all(|x| x.is_finite())) {
        return Err(FileError::malformed(
            path,
            anyhow::anyhow!("a vertex holds NaN or infinity"),
        ));
    }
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

/// The `vertex` element's `x y z` through `ply-rs-bw` (every PLY encoding and property type);
/// a vertex count the file's bytes cannot hold is refused before anything is read.
fn ply(bytes: &[u8]) -> Result<Vec<Point3<f64>>> {
    use ply_rs_bw::parser::Parser;
    use ply_rs_bw::ply::{DefaultElement, Property};
    let parser = Parser::<DefaultElement>::new();
    let mut reader = std::io::Cursor::new(bytes);
    let header = parser
        .read_header(&mut reader)
        .map_err(|e| anyhow::anyhow!("not a readable PLY header: {e}"))?;
    let declared = header
        .elements
        .get("vertex")
        .context("no vertex element")?
        .count;
    let body = bytes.len() - (reader.position() as usize).min(bytes.len());
    ensure!(
        declared <= body,
        "{declared} vertices declared, the file is truncated ({body} bytes after the header)"
    );
    let mut payload = parser
        .read_payload(&mut reader, &header)
        .map_err(|e| anyhow::anyhow!("the PLY body: {e}"))?;
    let vertices = payload.shift_remove("vertex").unwrap_or_default();
    ensure!(
        vertices.len() == declared,
        "{declared} vertices declared, {} read",
        vertices.len()
    );
    let coord = |v: &DefaultElement, k: &str| -> Result<f64> {
        Ok(
            match v
                .get(k)
                .with_context(|| format!("no vertex property {k}"))?
            {
                Property::Char(x) => *x as f64,
                Property::UChar(x) => *x as f64,
                Property::Short(x) => *x as f64,
                Property::UShort(x) => *x as f64,
                Property::Int(x) => *x as f64,
                Property::UInt(x) => *x as f64,
                Property::Float(x) => *x as f64,
                Property::Double(x) => *x,
                _ => bail!("vertex property {k} is a list"),
            },
        )
    };
    let out: Vec<Point3<f64>> = vertices
        .iter()
        .map(|v| Ok(Point3::new(coord(v, "x")?, coord(v, "y")?, coord(v, "z")?)))
        .collect::<Result<_>>()?;
    ensure!(!out.is_empty(), "no vertices");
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
