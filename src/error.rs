//! Typed errors at the boundary where hmdkit reads a user's file: a caller (a script, a GUI,
//! the Python side) can match on what went wrong instead of parsing text, and every variant
//! names the file. The CLI prints the same one-line message as before, `Display` with the
//! causes after it (`{:#}` through `anyhow`).
//!
//! Errors deeper inside a decoder stay `anyhow` chains: they become the `source` of
//! [`FileError::Malformed`] or [`FileError::Invalid`], so their text still says exactly which
//! packet, field or line is wrong.

use std::path::{Path, PathBuf};

/// Any error as a cause: what a decoder's `anyhow` chain or a parser's own error becomes.
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// What went wrong with one input file.
#[derive(Debug)]
pub enum FileError {
    /// The file could not be opened or read: missing, a directory, no permission.
    Unreadable {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The file's name does not say a format hmdkit reads for this input.
    UnknownType {
        /// The file.
        path: PathBuf,
        /// The kind of input: `event`, `camera`.
        what: &'static str,
        /// What the message says: the names that are read.
        hint: &'static str,
    },
    /// The file was read but is not valid for what it was read as; `what` says as what.
    Invalid {
        /// The file.
        path: PathBuf,
        /// What the file failed to be, such as `not a valid target file`.
        what: String,
        /// Why: the parser's or the check's own error.
        source: BoxError,
    },
    /// A decoder stopped on the file's content; the cause says where and why (a corrupt
    /// header, a truncated packet, ...).
    Malformed {
        /// The file.
        path: PathBuf,
        /// The decoder's error chain.
        source: BoxError,
    },
    /// The file or folder was read but is not what this input needs, with no deeper cause:
    /// a folder without the files it should hold, a file where a folder is needed.
    Unsuitable {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong, such as `no images (png, jpg, bmp, tif) in this folder`.
        what: String,
    },
    /// Two files that must agree do not (an `intri.yml` and its `extri.yml` naming other
    /// cameras).
    Inconsistent {
        /// The first file.
        path: PathBuf,
        /// The file it disagrees with.
        other: PathBuf,
        /// What differs.
        what: String,
    },
    /// The sensor or image size the file declares is outside what hmdkit accepts
    /// ([`crate::camera::MAX_IMAGE_SIDE`] a side): allocations follow from it, so a corrupt
    /// header stops here.
    SensorSize {
        /// The file (or stream) name.
        path: PathBuf,
        /// Declared width, pixels.
        width: u32,
        /// Declared height, pixels.
        height: u32,
        /// The largest side accepted, pixels.
        max: u32,
    },
}

impl std::fmt::Display for FileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = self.path().display();
        match self {
            Self::Unreadable { .. } => write!(f, "{p}: cannot read")?,
            Self::UnknownType { hint, .. } => write!(f, "{p}: {hint}")?,
            Self::Invalid { what, .. } => write!(f, "{p}: {what}")?,
            Self::Malformed { .. } => write!(f, "{p}")?,
            Self::Unsuitable { what, .. } => write!(f, "{p}: {what}")?,
            Self::Inconsistent { other, what, .. } => {
                write!(f, "{p} and {}: {what}", other.display())?
            }
            Self::SensorSize {
                width, height, max, ..
            } => write!(
                f,
                "{p}: the recording declares a {width}x{height} sensor; each side must be from 1 to {max} pixels (a corrupt header?)"
            )?,
        }
        if f.alternate() {
            let mut cause = std::error::Error::source(self);
            while let Some(c) = cause {
                write!(f, ": {c}")?;
                cause = c.source();
            }
        }
        Ok(())
    }
}

impl std::error::Error for FileError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Unreadable { source, .. } => Some(source),
            Self::Invalid { source, .. } | Self::Malformed { source, .. } => Some(source.as_ref()),
            Self::UnknownType { .. }
            | Self::SensorSize { .. }
            | Self::Inconsistent { .. }
            | Self::Unsuitable { .. } => None,
        }
    }
}

impl FileError {
    /// [`FileError::Unreadable`] for `path`.
    pub fn unreadable(path: &Path, source: std::io::Error) -> Self {
        Self::Unreadable {
            path: path.to_path_buf(),
            source,
        }
    }

    /// [`FileError::Invalid`] for `path`: it is not `what`, because of `source`.
    pub fn invalid(path: &Path, what: impl Into<String>, source: impl Into<BoxError>) -> Self {
        Self::Invalid {
            path: path.to_path_buf(),
            what: what.into(),
            source: source.into(),
        }
    }

    /// [`FileError::Malformed`] for `path`, unless `source` already is a [`FileError`] (an
    /// inner reader named the file itself), which is passed on unchanged.
    pub fn malformed(path: &Path, source: anyhow::Error) -> Self {
        match source.downcast::<FileError>() {
            Ok(e) => e,
            Err(source) => Self::Malformed {
                path: path.to_path_buf(),
                source: source.into(),
            },
        }
    }

    /// The file the error names.
    pub fn path(&self) -> &Path {
        match self {
            Self::Unreadable { path, .. }
            | Self::UnknownType { path, .. }
            | Self::Invalid { path, .. }
            | Self::Malformed { path, .. }
            | Self::Inconsistent { path, .. }
            | Self::Unsuitable { path, .. }
            | Self::SensorSize { path, .. } => path,
        }
    }
}

/// [`FileError::Unsuitable`] for `path`: it is not what is needed, `what` says why.
pub fn unsuitable(path: &Path, what: impl Into<String>) -> FileError {
    FileError::Unsuitable {
        path: path.to_path_buf(),
        what: what.into(),
    }
}

/// Read a whole text file, [`FileError::Unreadable`] if it cannot be.
pub fn read_text(path: &Path) -> Result<String, FileError> {
    std::fs::read_to_string(path).map_err(|e| FileError::unreadable(path, e))
}

/// Read a whole file, [`FileError::Unreadable`] if it cannot be.
pub fn read_bytes(path: &Path) -> Result<Vec<u8>, FileError> {
    std::fs::read(path).map_err(|e| FileError::unreadable(path, e))
}
