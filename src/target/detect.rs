//! Checkerboard detection on fisheye frames: OpenCV's SB detector, the classic detector as
//! a fallback with per-corner sub-pixel refinement, and one canonical corner order.

use anyhow::Result;
use nalgebra::Point2;
use opencv::core::{Point2f, Size, TermCriteria, TermCriteria_Type, Vector};
use opencv::prelude::*;
use opencv::{calib3d, imgproc};
use serde::Serialize;

use super::Target;
use crate::imageio::GrayImage;

/// Which detector found the board.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Detector {
    /// `findChessboardCornersSB` (sector-based, sub-pixel already).
    Sb,
    /// `findChessboardCorners` and `cornerSubPix`.
    Classic,
}

/// Corners found in one image, in the target's canonical order.
#[derive(Debug, Clone)]
pub struct Detection {
    pub corners: Vec<Point2<f64>>,
    pub detector: Detector,
}

/// Detect the target; `Ok(None)` when no detector finds the whole board.
pub fn detect_board(img: &GrayImage, target: &Target) -> Result<Option<Detection>> {
    let mat = img.to_mat()?;
    let (rows, cols) = (target.inner_corners.rows, target.inner_corners.cols);
    let size = Size::new(cols as i32, rows as i32);
    if let Some(d) = detect_sb_refined(&mat, rows, cols)? {
        return Ok(Some(d));
    }
    let mut found = Vector::<Point2f>::new();
    // FAST_CHECK: without it OpenCV 4.6 spends about 10 s on a frame where the board is cut off.
    let flags = calib3d::CALIB_CB_ADAPTIVE_THRESH
        | calib3d::CALIB_CB_NORMALIZE_IMAGE
        | calib3d::CALIB_CB_FAST_CHECK;
    if calib3d::find_chessboard_corners(&mat, size, &mut found, flags)?
        && found.len() == rows * cols
    {
        let coarse = to_points(&found);
        let refined = refine_subpix(&mat, &coarse, rows, cols, 0.3)?;
        return Ok(Some(Detection {
            corners: canonical_order(&refined, rows, cols),
            detector: Detector::Classic,
        }));
    }
    Ok(None)
}

/// SB: the quick search, then the exhaustive one. Both are refined by `cornerSubPix` with a
/// window scaled to the local square size, which measured more accurate on blurred frames
/// than SB's own accuracy mode and about 3x faster (docs/benchmarks.md).
fn detect_sb_refined(mat: &Mat, rows: usize, cols: usize) -> Result<Option<Detection>> {
    let size = Size::new(cols as i32, rows as i32);
    let base = calib3d::CALIB_CB_NORMALIZE_IMAGE;
    for flags in [
        base,
        base | calib3d::CALIB_CB_EXHAUSTIVE | calib3d::CALIB_CB_ACCURACY,
    ] {
        let mut found = Vector::<Point2f>::new();
        if calib3d::find_chessboard_corners_sb(&mat, size, &mut found, flags)?
            && found.len() == rows * cols
        {
            let refined = refine_subpix(mat, &to_points(&found), rows, cols, 0.15)?;
            return Ok(Some(Detection {
                corners: canonical_order(&refined, rows, cols),
                detector: Detector::Sb,
            }));
        }
    }
    Ok(None)
}

/// The baseline for benchmarks: SB in its own accuracy mode, no further refinement.
pub fn detect_board_sb_accuracy(img: &GrayImage, target: &Target) -> Result<Option<Detection>> {
    let mat = img.to_mat()?;
    let (rows, cols) = (target.inner_corners.rows, target.inner_corners.cols);
    let mut found = Vector::<Point2f>::new();
    let flags = calib3d::CALIB_CB_NORMALIZE_IMAGE
        | calib3d::CALIB_CB_ACCURACY
        | calib3d::CALIB_CB_EXHAUSTIVE;
    if calib3d::find_chessboard_corners_sb(
        &mat,
        Size::new(cols as i32, rows as i32),
        &mut found,
        flags,
    )? && found.len() == rows * cols
    {
        return Ok(Some(Detection {
            corners: canonical_order(&to_points(&found), rows, cols),
            detector: Detector::Sb,
        }));
    }
    Ok(None)
}

fn to_points(v: &Vector<Point2f>) -> Vec<Point2<f64>> {
    v.iter()
        .map(|p| Point2::new(p.x as f64, p.y as f64))
        .collect()
}

/// Distance from corner `i` to its nearest grid neighbour, pixels.
fn local_spacing(pts: &[Point2<f64>], rows: usize, cols: usize, i: usize) -> f64 {
    let (r, c) = (i / cols, i % cols);
    let mut d = f64::INFINITY;
    for (dr, dc) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
        let (nr, nc) = (r as i64 + dr, c as i64 + dc);
        if nr >= 0 && nc >= 0 && (nr as usize) < rows && (nc as usize) < cols {
            d = d.min((pts[nr as usize * cols + nc as usize] - pts[i]).norm());
        }
    }
    d
}

/// `cornerSubPix` per corner, with a window of about 40 % of the local square size.
///
/// A refinement that moves a corner by more than `max_move` of the local spacing is taken as
/// a failure (the window caught another edge) and the detector's corner is kept.
fn refine_subpix(
    mat: &Mat,
    pts: &[Point2<f64>],
    rows: usize,
    cols: usize,
    max_move: f64,
) -> Result<Vec<Point2<f64>>> {
    let crit = TermCriteria::new(
        TermCriteria_Type::COUNT as i32 + TermCriteria_Type::EPS as i32,
        40,
        1e-3,
    )?;
    let mut out = Vec::with_capacity(pts.len());
    for (i, p) in pts.iter().enumerate() {
        let spacing = local_spacing(pts, rows, cols, i);
        let half = (0.4 * spacing).clamp(2.0, 15.0).round() as i32;
        let mut one = Vector::<Point2f>::from_slice(&[Point2f::new(p.x as f32, p.y as f32)]);
        imgproc::corner_sub_pix(
            mat,
            &mut one,
            Size::new(half, half),
            Size::new(-1, -1),
            crit,
        )?;
        let q = one.get(0)?;
        let q = Point2::new(q.x as f64, q.y as f64);
        out.push(if (q - p).norm() <= (max_move * spacing).max(1.5) {
            q
        } else {
            *p
        });
    }
    Ok(out)
}

/// Put a `rows x cols` grid of corners in one order whatever corner a detector started at:
/// the traversal turns clockwise in the image (x along a row, y down the columns, seen
/// from the camera), and of the two such orders, corner 0 is nearer the image's top-left.
pub fn canonical_order(pts: &[Point2<f64>], rows: usize, cols: usize) -> Vec<Point2<f64>> {
    let at = |g: &dyn Fn(usize, usize) -> usize| -> Vec<Point2<f64>> {
        (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (r, c)))
            .map(|(r, c)| pts[g(r, c)])
            .collect()
    };
    let candidates: [Vec<Point2<f64>>; 4] = [
        at(&|r, c| r * cols + c),
        at(&|r, c| (rows - 1 - r) * cols + (cols - 1 - c)),
        at(&|r, c| r * cols + (cols - 1 - c)),
        at(&|r, c| (rows - 1 - r) * cols + c),
    ];
    let orientation = |g: &[Point2<f64>]| -> f64 {
        // Signed area of the outer quadrilateral (image y is down: positive = clockwise on screen).
        let q = [g[0], g[cols - 1], g[rows * cols - 1], g[(rows - 1) * cols]];
        (0..4)
            .map(|k| q[k].x * q[(k + 1) % 4].y - q[(k + 1) % 4].x * q[k].y)
            .sum()
    };
    candidates
        .into_iter()
        .filter(|g| orientation(g) > 0.0)
        .min_by(|a, b| (a[0].x + a[0].y).total_cmp(&(b[0].x + b[0].y)))
        .unwrap_or_else(|| pts.to_vec())
}

/// Draw detected corners on a copy of the image (for `--debug-dir`).
pub fn overlay(img: &GrayImage, target: &Target, det: Option<&Detection>) -> Result<Mat> {
    let mut colour = Mat::default();
    imgproc::cvt_color_def(&img.to_mat()?, &mut colour, imgproc::COLOR_GRAY2BGR)?;
    let size = Size::new(
        target.inner_corners.cols as i32,
        target.inner_corners.rows as i32,
    );
    match det {
        Some(d) => {
            let v: Vector<Point2f> = d
                .corners
                .iter()
                .map(|p| Point2f::new(p.x as f32, p.y as f32))
                .collect();
            calib3d::draw_chessboard_corners(&mut colour, size, &v, true)?;
            let p0 = d.corners[0];
            imgproc::circle(
                &mut colour,
                opencv::core::Point::new(p0.x.round() as i32, p0.y.round() as i32),
                8,
                opencv::core::Scalar::new(0.0, 0.0, 255.0, 0.0),
                2,
                imgproc::LINE_AA,
                0,
            )?;
        }
        None => {
            imgproc::put_text(
                &mut colour,
                "board not found",
                opencv::core::Point::new(10, 30),
                imgproc::FONT_HERSHEY_SIMPLEX,
                0.8,
                opencv::core::Scalar::new(0.0, 0.0, 255.0, 0.0),
                2,
                imgproc::LINE_AA,
                false,
            )?;
        }
    }
    Ok(colour)
}
