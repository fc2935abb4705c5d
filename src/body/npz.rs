//! Reading and writing numeric arrays in `.npz` archives (npyz), with any numeric dtype read
//! as `f64` or `i64` and Fortran-ordered arrays returned in C order.

use std::path::Path;

use anyhow::{Context, Result, bail};
use npyz::WriterBuilder;

use crate::error::FileError;

/// An array in C order.
#[derive(Debug, Clone, PartialEq)]
pub struct Array<T> {
    /// Dimensions, outermost first.
    pub shape: Vec<usize>,
    /// The values, row-major.
    pub data: Vec<T>,
}

/// An open `.npz` archive.
pub struct Npz {
    archive: npyz::npz::NpzArchive<std::io::BufReader<std::fs::File>>,
}

/// Reorder a Fortran-ordered buffer of `shape` to C order.
fn fortran_to_c<T: Copy>(shape: &[usize], data: Vec<T>) -> Vec<T> {
    let n = data.len();
    let mut out = Vec::with_capacity(n);
    let nd = shape.len();
    let mut idx = vec![0usize; nd];
    for _ in 0..n {
        // Fortran offset of the C-order index `idx`.
        let (mut off, mut stride) = (0, 1);
        for k in 0..nd {
            off += idx[k] * stride;
            stride *= shape[k];
        }
        out.push(data[off]);
        for k in (0..nd).rev() {
            idx[k] += 1;
            if idx[k] < shape[k] {
                break;
            }
            idx[k] = 0;
        }
    }
    out
}

macro_rules! read_as {
    ($self:ident, $name:ident, $out:ty, [$($t:ty),*]) => {{
        let mut last = String::new();
        $(
            if let Some(f) = $self
                .archive
                .by_name($name)
                .with_context(|| format!("cannot read array '{}'", $name))?
            {
                let shape: Vec<usize> = f.shape().iter().map(|s| *s as usize).collect();
                let fortran = f.order() == npyz::Order::Fortran;
                match f.into_vec::<$t>() {
                    Ok(v) => {
                        let v: Vec<$out> = v.into_iter().map(|x| x as $out).collect();
                        let data = if fortran { fortran_to_c(&shape, v) } else { v };
                        return Ok(Array { shape, data });
                    }
                    Err(e) => last = e.to_string(),
                }
            }
        )*
        bail!("array '{}' is not numeric ({last})", $name)
    }};
}

impl Npz {
    /// Open an `.npz` archive; arrays are read by name on demand. The arrays' errors do not
    /// name the file: the reader that opened it does ([`crate::error::FileError`]).
    pub fn open(path: &Path) -> Result<Self, FileError> {
        let archive = npyz::npz::NpzArchive::open(path).map_err(|e| match e.kind() {
            std::io::ErrorKind::InvalidData | std::io::ErrorKind::UnexpectedEof => {
                FileError::malformed(
                    path,
                    anyhow::Error::new(e).context("not a readable .npz archive"),
                )
            }
            _ => FileError::unreadable(path, e),
        })?;
        Ok(Self { archive })
    }

    /// Names of the arrays held.
    pub fn names(&self) -> Vec<String> {
        self.archive.array_names().map(str::to_string).collect()
    }

    /// Whether the archive holds `name`.
    pub fn has(&mut self, name: &str) -> bool {
        matches!(self.archive.by_name(name), Ok(Some(_)))
    }

    /// A numeric array as `f64`; missing arrays are an error naming the file.
    pub fn f64(&mut self, name: &str) -> Result<Array<f64>> {
        if !self.has(name) {
            bail!("no array '{name}'");
        }
        read_as!(
            self,
            name,
            f64,
            [f64, f32, i64, i32, u32, u64, i16, u16, u8, i8]
        )
    }

    /// An integer array as `i64`.
    pub fn i64(&mut self, name: &str) -> Result<Array<i64>> {
        if !self.has(name) {
            bail!("no array '{name}'");
        }
        read_as!(self, name, i64, [i64, i32, u32, u64, i16, u16, u8, i8])
    }
}

/// Arrays to write into an `.npz`, in order.
#[derive(Default)]
pub struct NpzOut {
    f64s: Vec<(String, Array<f64>)>,
    i64s: Vec<(String, Array<i64>)>,
}

impl NpzOut {
    /// Add a float64 array `name` of `shape`.
    pub fn f64(&mut self, name: &str, shape: &[usize], data: Vec<f64>) -> &mut Self {
        self.f64s.push((
            name.into(),
            Array {
                shape: shape.to_vec(),
                data,
            },
        ));
        self
    }

    /// Add an int64 array `name` of `shape`.
    pub fn i64(&mut self, name: &str, shape: &[usize], data: Vec<i64>) -> &mut Self {
        self.i64s.push((
            name.into(),
            Array {
                shape: shape.to_vec(),
                data,
            },
        ));
        self
    }

    /// Write the archive (uncompressed, as `numpy.savez`) atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        let mut buf = std::io::Cursor::new(Vec::new());
        {
            let mut w = npyz::npz::NpzWriter::new(&mut buf);
            for (name, a) in &self.f64s {
                add_array(&mut w, name, a)?;
            }
            for (name, a) in &self.i64s {
                add_array(&mut w, name, a)?;
            }
            w.zip_writer().finish()?;
        }
        crate::util::write_atomic(path, buf.get_ref())
    }
}

/// Write one array into an `.npz` being written.
fn add_array<T, W>(w: &mut npyz::npz::NpzWriter<W>, name: &str, a: &Array<T>) -> Result<()>
where
    T: npyz::AutoSerialize + Copy,
    W: std::io::Write + std::io::Seek,
{
    let shape: Vec<u64> = a.shape.iter().map(|s| *s as u64).collect();
    let mut out = w
        .array::<T>(name, Default::default())?
        .default_dtype()
        .shape(&shape)
        .begin_nd()?;
    out.extend(a.data.iter().copied())?;
    out.finish()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_fortran_order() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.npz");
        NpzOut::default()
            .f64("x", &[2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
            .i64("f", &[1, 3], vec![7, 8, 9])
            .write(&p)
            .unwrap();
        let mut z = Npz::open(&p).unwrap();
        let x = z.f64("x").unwrap();
        assert_eq!(x.shape, vec![2, 3]);
        assert_eq!(x.data, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(z.i64("f").unwrap().data, vec![7, 8, 9]);
        assert_eq!(z.f64("f").unwrap().data, vec![7.0, 8.0, 9.0]);
        let e = z.f64("nope").unwrap_err().to_string();
        assert!(e.contains("no array 'nope'"), "{e}");
        // Column-major [[1, 2, 3], [4, 5, 6]] is stored 1 4 2 5 3 6.
        assert_eq!(
            fortran_to_c(&[2, 3], vec![1, 4, 2, 5, 3, 6]),
            vec![1, 2, 3, 4, 5, 6]
        );
    }
}
