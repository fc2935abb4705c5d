//! Small helpers shared by the modules: atomic file output, progress bars, pickles, rigid
//! motions.

pub mod csv;
pub mod pickle;

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};

/// The mean of `v`, `None` when it is empty (callers say what an empty set stands for: NaN
/// for a metric with no frames, 0 for an error over no corners).
pub fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// A temporary file beside `path` (same folder, created if needed), to be renamed over it.
pub fn temp_beside(path: &Path) -> Result<tempfile::NamedTempFile> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir)
        .with_context(|| format!("{}: cannot create folder", dir.display()))?;
    let mut b = tempfile::Builder::new();
    b.prefix(".hmdkit-").suffix(".part");
    // Readable like any other output (temporary files default to owner-only).
    #[cfg(unix)]
    b.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o644));
    b.tempfile_in(dir)
        .with_context(|| format!("{}: cannot create a temporary file", dir.display()))
}

/// Write a file so that it either appears whole or not at all: the bytes go to a temporary
/// file beside `path`, which is then renamed over it.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut out = AtomicFile::create(path)?;
    out.write_all(bytes)
        .with_context(|| format!("{}: write failed", path.display()))?;
    out.finish()
}

/// A file written as a stream that appears at `path` only when [`AtomicFile::finish`]ed;
/// dropped unfinished, nothing is left behind.
pub struct AtomicFile {
    out: std::io::BufWriter<tempfile::NamedTempFile>,
    path: std::path::PathBuf,
}

impl AtomicFile {
    /// A temporary file beside `path`, renamed to it by `finish`.
    pub fn create(path: &Path) -> Result<Self> {
        Ok(Self {
            out: std::io::BufWriter::new(temp_beside(path)?),
            path: path.to_path_buf(),
        })
    }

    /// Flush and rename into place.
    pub fn finish(self) -> Result<()> {
        let path = self.path;
        let tmp = self
            .out
            .into_inner()
            .map_err(|e| e.into_error())
            .with_context(|| format!("{}: write failed", path.display()))?;
        tmp.as_file().sync_all().ok();
        tmp.persist(&path)
            .map_err(|e| e.error)
            .with_context(|| format!("{}: cannot rename into place", path.display()))?;
        Ok(())
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.out.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

/// A counter of items read on stderr, for work of unknown length (hidden when `quiet`).
pub fn spinner(what: &str, quiet: bool) -> indicatif::ProgressBar {
    if quiet {
        return indicatif::ProgressBar::hidden();
    }
    let pb = indicatif::ProgressBar::new_spinner();
    pb.set_style(
        indicatif::ProgressStyle::with_template("{msg:>12} {spinner} {human_pos} {elapsed}")
            .expect("valid template"),
    );
    pb.set_message(what.to_string());
    pb
}

/// A progress bar on stderr, hidden when stderr is not a terminal or `quiet` is set.
pub fn progress(len: u64, what: &str, quiet: bool) -> indicatif::ProgressBar {
    if quiet {
        return indicatif::ProgressBar::hidden();
    }
    let pb = indicatif::ProgressBar::new(len);
    pb.set_style(
        indicatif::ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

/// Upper median of a list (0 for an empty one).
pub fn median(v: &[f64]) -> f64 {
    if v.is_empty() { 0.0 } else { quantile(v, 0.5) }
}

/// The `q`-quantile (0..1) of `v` (nearest rank), `NaN` when empty.
pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((q * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)]
}

#[cfg(test)]
mod tests {
    #[test]
    fn median_is_the_upper_median_and_quantiles_are_nearest_rank() {
        assert_eq!(super::median(&[]), 0.0);
        assert_eq!(super::median(&[3.0, 1.0]), 3.0);
        assert_eq!(super::median(&[5.0, 1.0, 4.0, 2.0]), 4.0);
        assert_eq!(super::median(&[5.0, 1.0, 4.0]), 4.0);
        let v: Vec<f64> = (0..101).map(f64::from).collect();
        assert_eq!(super::quantile(&v, 0.9), 90.0);
        assert_eq!(super::quantile(&v, 0.99), 99.0);
        assert!(super::quantile(&[], 0.5).is_nan());
    }
}
