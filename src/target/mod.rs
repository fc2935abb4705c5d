//! Calibration targets (`calib_targets/*.yaml`) and their detection in images.

pub mod board_frame;
pub mod detect;
pub mod part;
pub mod through_model;

use std::path::Path;

use anyhow::{Result, ensure};

/// The most inner corners a side of a target may have: far beyond any printed board (tens a
/// side), so that a mistyped count is refused before the corners are allocated and rendered.
pub const MAX_INNER_CORNERS: usize = 1000;
use nalgebra::Point3;
use serde::{Deserialize, Serialize};

/// A checkerboard target.
///
/// Board frame: origin at the first inner corner, x along a row of inner corners (columns),
/// y down the columns (rows), z = x × y (into the board, away from a camera that sees the
/// printed side). Corner `(i, j)` (row `i`, column `j`) is at `(j s, i s, 0)`, index `i * cols + j`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Target {
    /// A short name for reports.
    pub name: String,
    /// Only `checkerboard` for now.
    pub kind: String,
    /// Inner corners.
    pub inner_corners: InnerCorners,
    /// Edge of one square, metres.
    pub square_size_m: f64,
    /// White border around the outer squares, in squares (for rendering).
    #[serde(default = "default_margin")]
    pub margin_squares: f64,
    /// Free-text note on markers or origin conventions of the physical board.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub origin_note: Option<String>,
}

fn default_margin() -> f64 {
    0.6
}

/// Inner-corner counts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InnerCorners {
    /// Inner-corner rows.
    pub rows: usize,
    /// Inner-corner columns.
    pub cols: usize,
}

impl Target {
    /// A checkerboard with `rows x cols` inner corners.
    pub fn checkerboard(name: &str, rows: usize, cols: usize, square_size_m: f64) -> Self {
        Self {
            name: name.into(),
            kind: "checkerboard".into(),
            inner_corners: InnerCorners { rows, cols },
            square_size_m,
            margin_squares: default_margin(),
            origin_note: None,
        }
    }

    /// Read and check a target file.
    pub fn load(path: &Path) -> Result<Self, crate::error::FileError> {
        use crate::error::FileError;
        let text = crate::error::read_text(path)?;
        let t: Target = serde_yaml_ng::from_str(&text)
            .map_err(|e| FileError::invalid(path, "not a valid target file", e))?;
        t.validate()
            .map_err(|e| FileError::invalid(path, "invalid target", e))?;
        if let Some(w) = t.size_warning() {
            log::warn!("{}: {w}", path.display());
        }
        Ok(t)
    }

    /// A warning for a square size no printed board has (over 0.5 m or under 2 mm): most
    /// often millimetres written as metres. Poses scale with it.
    pub fn size_warning(&self) -> Option<String> {
        let s = self.square_size_m;
        (!(0.002..=0.5).contains(&s)).then(|| {
            format!(
                "square_size_m is {s} m{}: board poses and distances scale with it",
                if s > 0.5 {
                    format!(" (millimetres? {} mm is {} m)", s, s / 1000.0)
                } else {
                    String::new()
                }
            )
        })
    }

    /// Check the numbers.
    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.kind == "checkerboard",
            "kind '{}' is not supported (only checkerboard)",
            self.kind
        );
        ensure!(
            self.inner_corners.rows >= 2 && self.inner_corners.cols >= 2,
            "needs at least 2x2 inner corners"
        );
        ensure!(
            self.inner_corners.rows <= MAX_INNER_CORNERS
                && self.inner_corners.cols <= MAX_INNER_CORNERS,
            "{}x{} inner corners: at most {MAX_INNER_CORNERS} a side",
            self.inner_corners.rows,
            self.inner_corners.cols
        );
        ensure!(
            self.square_size_m.is_finite() && self.square_size_m > 0.0,
            "square_size_m must be positive"
        );
        ensure!(
            self.margin_squares.is_finite() && self.margin_squares >= 0.0,
            "margin_squares must be >= 0"
        );
        Ok(())
    }

    /// Whether a half turn maps the board onto itself, colours included (both square counts
    /// odd or both even): then its corner labelling is defined only up to that turn.
    pub fn is_half_turn_symmetric(&self) -> bool {
        (self.inner_corners.rows + self.inner_corners.cols).is_multiple_of(2)
    }

    /// Number of inner corners.
    pub fn corner_count(&self) -> usize {
        self.inner_corners.rows * self.inner_corners.cols
    }

    /// Inner corners in the board frame, metres, row-major.
    pub fn corners_board(&self) -> Vec<Point3<f64>> {
        self.corners_of_grid(self.inner_corners.rows, self.inner_corners.cols)
    }

    /// A `rows x cols` grid of this board's squares from corner 0, metres, row-major: the
    /// corners of a part of the board ([`part::detect_board_or_part`]).
    pub fn corners_of_grid(&self, rows: usize, cols: usize) -> Vec<Point3<f64>> {
        let s = self.square_size_m;
        (0..rows)
            .flat_map(|i| (0..cols).map(move |j| Point3::new(j as f64 * s, i as f64 * s, 0.0)))
            .collect()
    }

    /// Board reflectance at board-frame `(x, y)` metres: `Some(true)` white, `Some(false)`
    /// black, `None` off the board.
    pub fn is_white(&self, x: f64, y: f64) -> Option<bool> {
        let s = self.square_size_m;
        let (gx, gy) = (x / s + 1.0, y / s + 1.0); // outer squares start one square before corner 0
        let (nx, ny) = (
            (self.inner_corners.cols + 1) as f64,
            (self.inner_corners.rows + 1) as f64,
        );
        let m = self.margin_squares;
        if gx < -m || gy < -m || gx > nx + m || gy > ny + m {
            return None;
        }
        if gx < 0.0 || gy < 0.0 || gx >= nx || gy >= ny {
            return Some(true);
        }
        Some((gx.floor() as i64 + gy.floor() as i64) % 2 == 1)
    }
}
