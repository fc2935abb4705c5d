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

/// The grid found continues past the target's corners. In every image of a batch, the target
/// file is wrong; in some only, those images show something else (a bigger board partly
/// outside the frame, a second board), and batch callers skip them by name
/// ([`is_grid_mismatch`]).
#[derive(Debug, Clone, thiserror::Error)]
#[error(
    "the board has more inner corners than the target '{target}' ({rows}x{cols}): there are checker corners past the grid ({side}); check the target file"
)]
pub struct GridContinues {
    /// The target's name.
    pub target: String,
    /// The target's inner-corner rows.
    pub rows: usize,
    /// The target's inner-corner columns.
    pub cols: usize,
    /// Where corners continue past the grid.
    pub side: &'static str,
}

/// Whether a detection error is a [`GridContinues`].
pub fn is_grid_mismatch(e: &anyhow::Error) -> bool {
    e.downcast_ref::<GridContinues>().is_some()
}

/// For a board found in no image: that `inner_corners` counts corners, not squares, and,
/// when the board is found with one row and one column fewer in one of `images` (the square
/// counts given instead), the counts to write.
pub fn count_hint(images: &[GrayImage], target: &Target) -> String {
    let (r, c) = (target.inner_corners.rows, target.inner_corners.cols);
    let base = format!(
        "inner_corners counts the corners where four squares meet (a board of {}x{} squares \
         has {r}x{c})",
        r + 1,
        c + 1
    );
    if r > 2 && c > 2 {
        let mut fewer = target.clone();
        fewer.inner_corners = super::InnerCorners {
            rows: r - 1,
            cols: c - 1,
        };
        if images
            .iter()
            .any(|img| matches!(detect_board(img, &fewer), Ok(Some(_))))
        {
            return format!(
                "{base}; the board is found with {}x{} inner corners: set inner_corners: \
                 {{rows: {}, cols: {}}}",
                r - 1,
                c - 1,
                r - 1,
                c - 1
            );
        }
    }
    base
}

/// Images or views whose grid runs past a target's corners ([`GridContinues`]: a bigger board
/// partly outside the frame, a second board): each is skipped with a warning that names it,
/// and only when no image shows the board as the target says is the target file called
/// wrong. Shared by parallel detections (`&self`).
#[derive(Default)]
pub struct GridMismatches {
    count: std::sync::atomic::AtomicUsize,
    first: std::sync::Mutex<Option<anyhow::Error>>,
}

impl GridMismatches {
    /// The detection of the image or view `what`: `None` (skipped, warned, counted) on a grid
    /// mismatch; other errors name `what`.
    pub fn skip<T>(&self, what: &dyn std::fmt::Display, r: Result<T>) -> Result<Option<T>> {
        match r {
            Ok(v) => Ok(Some(v)),
            Err(e) if is_grid_mismatch(&e) => {
                log::warn!("{what}: {e:#}; skipped");
                self.count
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                self.first
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .get_or_insert(e.context(what.to_string()));
                Ok(None)
            }
            Err(e) => Err(e.context(what.to_string())),
        }
    }

    /// After a set of `images` of which `found` showed the board as the target says: the
    /// first mismatch as the error when none did.
    pub fn fail_if_none_found(&self, images: usize, found: usize) -> Result<()> {
        let n = self.count.load(std::sync::atomic::Ordering::Relaxed);
        match self.first.lock().unwrap_or_else(|p| p.into_inner()).take() {
            Some(e) if found == 0 => Err(e.context(if n == images {
                format!("in every one of the {images} image(s)")
            } else {
                format!(
                    "in {n} of the {images} image(s); no image shows the board as the target says"
                )
            })),
            _ => Ok(()),
        }
    }

    /// After a set of `images`: the first mismatch as the error when every image showed one.
    pub fn fail_if_every_image(&self, images: usize) -> Result<()> {
        let n = self.count.load(std::sync::atomic::Ordering::Relaxed);
        if n == images {
            self.fail_if_none_found(images, 0)
        } else {
            Ok(())
        }
    }
}

/// Which detector found the board.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Detector {
    /// `findChessboardCornersSB` (sector-based, sub-pixel already).
    Sb,
    /// `findChessboardCorners` and `cornerSubPix`.
    Classic,
    /// SB allowed to grow a grid from a 3x3 seed (`CALIB_CB_LARGER`) where no detector finds
    /// the whole board: the largest rectangular part of it
    /// ([`super::part::detect_board_or_part`]).
    SbPart,
}

/// Corners found in one image, in the target's canonical order.
#[derive(Debug, Clone)]
pub struct Detection {
    /// The corners, pixels, in the target's canonical order.
    pub corners: Vec<Point2<f64>>,
    /// The detector that found them.
    pub detector: Detector,
    /// Rows and columns of `corners`: the target's inner corners for a whole board, fewer for
    /// a part of it ([`Detector::SbPart`]).
    pub grid: (usize, usize),
}

impl Detection {
    /// Whether only a part of the board was found.
    pub fn is_part(&self) -> bool {
        self.detector == Detector::SbPart
    }
}

/// Detect the target; `Ok(None)` when no detector finds the whole board. Corners come in the
/// canonical order; for a board that a half turn does not map onto itself (one odd and one
/// even square count), the square's colour fixes corner 0 as well (black outer square
/// diagonally outside corner 0), so every view labels the board the same physical way.
pub fn detect_board(img: &GrayImage, target: &Target) -> Result<Option<Detection>> {
    detect_board_with(img, target, &Search::default())
}

/// How [`detect_board_with`] searches.
#[derive(Debug, Clone)]
pub struct Search {
    /// The detectors search a copy reduced by this factor (<= 1); `None`: large images are
    /// reduced to about 0.6 MP. Corners are refined at full resolution either way, so a crop of
    /// a large frame searched at the frame's scale gives the frame's corners at a fraction of
    /// the cost.
    pub scale: Option<f64>,
    /// Fall back to SB's exhaustive search (and the classic detector) when the quick search
    /// fails: more robust, but about 5 times the cost of a success on a frame without a board.
    pub exhaustive: bool,
}

impl Default for Search {
    fn default() -> Self {
        Self {
            scale: None,
            exhaustive: true,
        }
    }
}

/// [`detect_board`] with the search chosen by `search`.
pub fn detect_board_with(
    img: &GrayImage,
    target: &Target,
    search: &Search,
) -> Result<Option<Detection>> {
    let mat = img.to_mat()?;
    let Some(mut d) = detect_board_unoriented(&mat, target, search)? else {
        return Ok(None);
    };
    let (rows, cols) = (target.inner_corners.rows, target.inner_corners.cols);
    if let Some(side) = grid_continues(img, &mat, &d.corners, rows, cols)? {
        return Err(GridContinues {
            target: target.name.clone(),
            rows,
            cols,
            side,
        }
        .into());
    }
    if !target.is_half_turn_symmetric() {
        d.corners = orient_by_colour(img, &d.corners, target.inner_corners.cols);
    }
    Ok(Some(d))
}

/// The corners of the axis-aligned box around `pts` (top-left, bottom-right).
pub fn bounding_box(pts: &[Point2<f64>]) -> (Point2<f64>, Point2<f64>) {
    pts.iter().fold(
        (
            Point2::new(f64::MAX, f64::MAX),
            Point2::new(f64::MIN, f64::MIN),
        ),
        |(lo, hi), p| {
            (
                Point2::new(lo.x.min(p.x), lo.y.min(p.y)),
                Point2::new(hi.x.max(p.x), hi.y.max(p.y)),
            )
        },
    )
}

/// Bilinear grey level at `p`; `None` outside the image.
pub(super) fn bilinear(img: &GrayImage, p: Point2<f64>) -> Option<f64> {
    let (x0, y0) = (p.x.floor(), p.y.floor());
    if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= img.width as f64 || y0 + 1.0 >= img.height as f64 {
        return None;
    }
    let (fx, fy) = (p.x - x0, p.y - y0);
    let at = |x: usize, y: usize| img.data[y * img.width as usize + x] as f64;
    let (x, y) = (x0 as usize, y0 as usize);
    Some(
        (1.0 - fy) * ((1.0 - fx) * at(x, y) + fx * at(x + 1, y))
            + fy * ((1.0 - fx) * at(x, y + 1) + fx * at(x + 1, y + 1)),
    )
}

/// Checker-corner evidence at `p`: on the ellipse `p + cos(a) u + sin(a) v`, the number of
/// sign changes of the grey level about its mean (4 at an X-corner) and the mean absolute
/// deviation.
fn saddle(
    img: &GrayImage,
    p: Point2<f64>,
    u: nalgebra::Vector2<f64>,
    v: nalgebra::Vector2<f64>,
) -> Option<(usize, f64)> {
    const N: usize = 24;
    let mut s = Vec::with_capacity(N);
    for k in 0..N {
        let a = std::f64::consts::TAU * k as f64 / N as f64;
        s.push(bilinear(img, p + u * a.cos() + v * a.sin())?);
    }
    let m = s.iter().sum::<f64>() / N as f64;
    let above: Vec<bool> = s.iter().map(|x| *x > m).collect();
    let flips: Vec<usize> = (0..N).filter(|&k| above[k] != above[(k + 1) % N]).collect();
    // An X-corner has four sectors of about 90 deg each; a run shorter than 60 deg (a thin
    // white margin against a dark background, say) does not count as a sector.
    let balanced =
        flips.len() == 4 && (0..4).all(|j| (flips[(j + 1) % 4] + N - flips[j]) % N >= N / 6);
    let changes = if balanced { 4 } else { flips.len().max(1) * 10 };
    Some((
        changes,
        s.iter().map(|x| (x - m).abs()).sum::<f64>() / N as f64,
    ))
}

/// The contrast to expect at a checker corner: the mean deviation on a circle through two black
/// and two white sectors, half the black-white difference, taken from the spread of grey levels
/// over the bounding box of `pts` (5th to 95th percentile); `None` for a box of a few pixels.
pub(super) fn corner_contrast(img: &GrayImage, pts: &[Point2<f64>]) -> Option<f64> {
    let (lo, hi) = bounding_box(pts);
    let mut grey: Vec<f64> = Vec::new();
    let (x0, x1) = (
        lo.x.max(0.0) as u32,
        (hi.x.max(0.0) as u32).min(img.width.saturating_sub(1)),
    );
    let (y0, y1) = (
        lo.y.max(0.0) as u32,
        (hi.y.max(0.0) as u32).min(img.height.saturating_sub(1)),
    );
    for y in (y0..=y1).step_by(2) {
        for x in (x0..=x1).step_by(2) {
            grey.push(img.data[(y * img.width + x) as usize] as f64);
        }
    }
    if grey.len() < 16 {
        return None;
    }
    grey.sort_by(f64::total_cmp);
    let pct = |q: f64| grey[((grey.len() - 1) as f64 * q) as usize];
    Some(0.5 * (pct(0.95) - pct(0.05)))
}

/// Whether `p` is a checker corner: four balanced sectors on a circle of 0.3 `spacing` with at
/// least 0.4 of the expected `contrast` ([`corner_contrast`]). The corners of the board's
/// outer squares against its margin or the background have two sectors and fail.
pub(super) fn is_checker_corner(
    img: &GrayImage,
    p: Point2<f64>,
    spacing: f64,
    contrast: f64,
) -> bool {
    let (u, v) = (
        nalgebra::Vector2::new(spacing, 0.0),
        nalgebra::Vector2::new(0.0, spacing),
    );
    is_checker_corner_in_grid(img, p, u, v, contrast)
}

/// [`is_checker_corner`] for a corner of a grid whose steps at `p` are `u` (to the next
/// corner along a row) and `v` (along a column), pixels: sampled on the ellipse a circle of
/// 0.3 square about the corner maps to, so that the four sectors stay balanced where the
/// view shears or foreshortens the squares (near a fisheye's rim, where a circle sees
/// unequal sectors).
pub(super) fn is_checker_corner_in_grid(
    img: &GrayImage,
    p: Point2<f64>,
    u: nalgebra::Vector2<f64>,
    v: nalgebra::Vector2<f64>,
    contrast: f64,
) -> bool {
    saddle(img, p, 0.3 * u, 0.3 * v).is_some_and(|(n, dev)| n == 4 && dev > 0.4 * contrast)
}

/// Whether the image shows anything at `p` for a grid with steps `u`, `v` there: inside the
/// image by half a step, and not flat (the grey level on the ellipse of 0.3 steps deviates by
/// at least 0.15 of the corner `contrast`; outside a fisheye's circle it does not).
pub(super) fn shows_something(
    img: &GrayImage,
    p: Point2<f64>,
    u: nalgebra::Vector2<f64>,
    v: nalgebra::Vector2<f64>,
    contrast: f64,
) -> bool {
    let m = 0.5 * u.norm().min(v.norm());
    let inside = p.x >= m
        && p.y >= m
        && p.x <= img.width as f64 - 1.0 - m
        && p.y <= img.height as f64 - 1.0 - m;
    inside && saddle(img, p, 0.3 * u, 0.3 * v).is_some_and(|(_, dev)| dev >= 0.15 * contrast)
}

/// The grid steps at corner `i` of a `rows x cols` grid: to the next corner along its row and
/// along its column (central differences inside, one-sided on the edges), pixels.
pub(super) fn grid_steps(
    pts: &[Point2<f64>],
    rows: usize,
    cols: usize,
    i: usize,
) -> (nalgebra::Vector2<f64>, nalgebra::Vector2<f64>) {
    let (r, c) = (i / cols, i % cols);
    let at = |r: usize, c: usize| pts[r * cols + c];
    let step = |a: Point2<f64>, b: Point2<f64>, n: f64| (b - a) / n;
    let (c0, c1) = (c.saturating_sub(1), (c + 1).min(cols - 1));
    let (r0, r1) = (r.saturating_sub(1), (r + 1).min(rows - 1));
    (
        step(at(r, c0), at(r, c1), (c1 - c0).max(1) as f64),
        step(at(r0, c), at(r1, c), (r1 - r0).max(1) as f64),
    )
}

/// Where a detected grid misses checker corners of the board: one step past an outer row or
/// column (`top`, `bottom`, `left`, `right` in corner order), or half-way between neighbours
/// (a grid that skips every other corner). Either means the board has more inner corners than
/// the target says.
fn grid_continues(
    img: &GrayImage,
    mat: &Mat,
    pts: &[Point2<f64>],
    rows: usize,
    cols: usize,
) -> Result<Option<&'static str>> {
    if rows < 3 || cols < 3 {
        return Ok(None);
    }
    let crit = subpix_criteria()?;
    let spacing = |i: usize| local_spacing(pts, rows, cols, i);
    let Some(contrast) = corner_contrast(img, pts) else {
        return Ok(None);
    };
    let cell = |r0: usize, c0: usize| {
        let cell = [(r0, c0), (r0, c0 + 1), (r0 + 1, c0), (r0 + 1, c0 + 1)];
        homography4(
            &cell.map(|(y, x)| (x as f64, y as f64)),
            &cell.map(|(y, x)| pts[y * cols + x]),
        )
    };
    let beyond = |h: nalgebra::Matrix3<f64>, c: f64, r: f64| {
        let q = h * nalgebra::Vector3::new(c, r, 1.0);
        Point2::new(q.x / q.z, q.y / q.z)
    };
    let (ri, ci) = (rows as f64, cols as f64);
    // (cell row, cell column, grid column, grid row) of each probe.
    type Probe = (usize, usize, f64, f64);
    let sides: [(&'static str, Vec<Probe>); 4] = [
        (
            "top",
            (0..cols - 1).map(|c| (0, c, c as f64, -1.0)).collect(),
        ),
        (
            "bottom",
            (0..cols - 1).map(|c| (rows - 2, c, c as f64, ri)).collect(),
        ),
        (
            "left",
            (0..rows - 1).map(|r| (r, 0, -1.0, r as f64)).collect(),
        ),
        (
            "right",
            (0..rows - 1).map(|r| (r, cols - 2, ci, r as f64)).collect(),
        ),
    ];
    for (name, probes) in sides {
        let mut hits = 0;
        for &(r0, c0, c, r) in &probes {
            let Some(h) = cell(r0, c0) else { continue };
            let sp = spacing(r0 * cols + c0);
            let q = beyond(h, c, r);
            // Extrapolation under strong distortion can miss by a fraction of a square.
            let q = if bilinear(img, q).is_some() {
                refine_one(mat, q, sp, 0.35, crit)?.unwrap_or(q)
            } else {
                q
            };
            if is_checker_corner(img, q, sp, contrast) {
                hits += 1;
            }
        }
        log::debug!("grid_continues: {name}: {hits} of {} probes", probes.len());
        if hits * 4 >= probes.len() * 3 {
            return Ok(Some(name));
        }
    }
    // A grid that skips corners: half-way between neighbours there are checker corners too.
    for (name, step) in [
        ("between the corners of each row", 1),
        ("between the rows", cols),
    ] {
        let pairs: Vec<usize> = (0..pts.len())
            .filter(|&i| i + step < pts.len() && (step != 1 || (i + 1) % cols != 0))
            .collect();
        let hits = pairs
            .iter()
            .filter(|&&i| {
                let (a, b) = (pts[i], pts[i + step]);
                let q = Point2::from((a.coords + b.coords) / 2.0);
                is_checker_corner(img, q, 0.5 * (b - a).norm(), contrast)
            })
            .count();
        log::debug!(
            "grid_continues: {name}: {hits} of {} midpoints",
            pairs.len()
        );
        if !pairs.is_empty() && hits * 4 >= pairs.len() * 3 {
            return Ok(Some(name));
        }
    }
    Ok(None)
}

/// Mean grey level of a 3x3 patch at `p` (clamped to the image).
fn sample(img: &GrayImage, p: Point2<f64>) -> f64 {
    let mut acc = 0.0;
    for dy in -1..=1 {
        for dx in -1..=1 {
            let x = (p.x.round() as i64 + dx).clamp(0, img.width as i64 - 1) as usize;
            let y = (p.y.round() as i64 + dy).clamp(0, img.height as i64 - 1) as usize;
            acc += img.data[y * img.width as usize + x] as f64;
        }
    }
    acc / 9.0
}

/// Of the canonical order and its half turn, the one whose corner 0 has the black square
/// diagonally outside it.
pub fn orient_by_colour(img: &GrayImage, pts: &[Point2<f64>], cols: usize) -> Vec<Point2<f64>> {
    let outer = |g: &[Point2<f64>]| -> f64 {
        let (p0, px, py) = (g[0], g[1], g[cols]);
        sample(img, p0 - (px - p0) * 0.5 - (py - p0) * 0.5)
    };
    let turned: Vec<Point2<f64>> = pts.iter().rev().copied().collect();
    if outer(&turned) < outer(pts) {
        turned
    } else {
        pts.to_vec()
    }
}

fn detect_board_unoriented(
    mat: &Mat,
    target: &Target,
    search: &Search,
) -> Result<Option<Detection>> {
    let (rows, cols) = (target.inner_corners.rows, target.inner_corners.cols);
    let (small, scale) = search_image(mat, search.scale)?;
    if let Some(d) = detect_sb_refined(mat, &small, scale, rows, cols, search.exhaustive)? {
        return Ok(Some(d));
    }
    if !search.exhaustive {
        return Ok(None);
    }
    // The classic detector of OpenCV 4.6 measured 30 s (failing) on a 2 MP frame with two
    // boards, even reduced to 0.6 MP: it is the fallback for images up to 0.5 MP only.
    if small.rows() * small.cols() > 500_000 {
        return Ok(None);
    }
    let size = Size::new(cols as i32, rows as i32);
    let mut found = Vector::<Point2f>::new();
    // FAST_CHECK: without it OpenCV 4.6 spends about 10 s on a frame where the board is cut off.
    let flags = calib3d::CALIB_CB_ADAPTIVE_THRESH
        | calib3d::CALIB_CB_NORMALIZE_IMAGE
        | calib3d::CALIB_CB_FAST_CHECK;
    if calib3d::find_chessboard_corners(&small, size, &mut found, flags)?
        && found.len() == rows * cols
    {
        let coarse = to_full(&found, scale);
        let refined = refine_subpix(mat, &coarse, rows, cols, 0.3)?;
        let refined = repair_grid(mat, refined, rows, cols)?;
        return Ok(Some(Detection {
            corners: canonical_order(&refined, rows, cols),
            detector: Detector::Classic,
            grid: (rows, cols),
        }));
    }
    Ok(None)
}

/// The image the detectors search: large images (RGB studio cameras) are reduced to about
/// 0.6 MP, since the detectors' cost grows fast with the pixel count (minutes for SB's
/// exhaustive mode and 15 s for the classic detector on a 2 MP frame with two boards).
/// Corners are refined at full resolution afterwards.
pub(super) fn search_image(mat: &Mat, search_scale: Option<f64>) -> Result<(Mat, f64)> {
    let scale = search_scale.map_or_else(
        || search_scale_of(mat.cols() as u32, mat.rows() as u32),
        |s| s.clamp(0.05, 1.0),
    );
    if scale >= 1.0 {
        return Ok((mat.clone(), 1.0));
    }
    let mut m = Mat::default();
    imgproc::resize(
        mat,
        &mut m,
        Size::new(0, 0),
        scale,
        scale,
        imgproc::INTER_AREA,
    )?;
    Ok((m, scale))
}

/// The scale at which a `width x height` image is searched: 1 up to 1 MP, else about 0.6 MP.
pub fn search_scale_of(width: u32, height: u32) -> f64 {
    let pixels = width as f64 * height as f64;
    if pixels <= 1.0e6 {
        1.0
    } else {
        (0.6e6 / pixels).sqrt()
    }
}

/// Corners found on the search image, in full-resolution pixels (pixel centres map as
/// `(x + 0.5) / scale - 0.5`).
pub(super) fn to_full(found: &Vector<Point2f>, scale: f64) -> Vec<Point2<f64>> {
    to_points(found)
        .into_iter()
        .map(|p| Point2::new((p.x + 0.5) / scale - 0.5, (p.y + 0.5) / scale - 0.5))
        .collect()
}

/// SB: the quick search, then the exhaustive one. Both are refined by `cornerSubPix` with a
/// window scaled to the local square size, which measured more accurate on blurred frames
/// than SB's own accuracy mode and faster (figures in docs/benchmarks.md).
fn detect_sb_refined(
    mat: &Mat,
    small: &Mat,
    scale: f64,
    rows: usize,
    cols: usize,
    exhaustive: bool,
) -> Result<Option<Detection>> {
    let size = Size::new(cols as i32, rows as i32);
    let base = calib3d::CALIB_CB_NORMALIZE_IMAGE;
    let modes = [
        base,
        base | calib3d::CALIB_CB_EXHAUSTIVE | calib3d::CALIB_CB_ACCURACY,
    ];
    for flags in &modes[..if exhaustive { 2 } else { 1 }] {
        let flags = *flags;
        let mut found = Vector::<Point2f>::new();
        seed_opencv_rng()?;
        if calib3d::find_chessboard_corners_sb(small, size, &mut found, flags)?
            && found.len() == rows * cols
        {
            let max_move = if scale < 1.0 { 0.3 } else { 0.15 };
            let refined = refine_subpix(mat, &to_full(&found, scale), rows, cols, max_move)?;
            let refined = repair_grid(mat, refined, rows, cols)?;
            return Ok(Some(Detection {
                corners: canonical_order(&refined, rows, cols),
                detector: Detector::Sb,
                grid: (rows, cols),
            }));
        }
    }
    Ok(None)
}

/// Seed OpenCV's random generator of this thread (`cv::theRNG`). SB draws from it, so
/// without a fixed seed its result depends on what ran on the thread before: a detection
/// would change with the order rayon hands images to threads. Called before every SB call.
pub(super) fn seed_opencv_rng() -> Result<()> {
    opencv::core::set_rng_seed(-1)?;
    Ok(())
}

/// The baseline for benchmarks: SB in its own accuracy mode, no further refinement.
pub fn detect_board_sb_accuracy(img: &GrayImage, target: &Target) -> Result<Option<Detection>> {
    let mat = img.to_mat()?;
    let (rows, cols) = (target.inner_corners.rows, target.inner_corners.cols);
    let mut found = Vector::<Point2f>::new();
    let flags = calib3d::CALIB_CB_NORMALIZE_IMAGE
        | calib3d::CALIB_CB_ACCURACY
        | calib3d::CALIB_CB_EXHAUSTIVE;
    seed_opencv_rng()?;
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
            grid: (rows, cols),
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
pub(super) fn local_spacing(pts: &[Point2<f64>], rows: usize, cols: usize, i: usize) -> f64 {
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
pub(super) fn refine_subpix(
    mat: &Mat,
    pts: &[Point2<f64>],
    rows: usize,
    cols: usize,
    max_move: f64,
) -> Result<Vec<Point2<f64>>> {
    Ok(refine_each(mat, pts, rows, cols, max_move)?
        .into_iter()
        .zip(pts)
        .map(|(r, p)| r.unwrap_or(*p))
        .collect())
}

/// [`refine_one`] for each corner of a `rows x cols` grid with its local spacing: `None`
/// where the refinement moved a corner more than `max_move` of it.
pub(super) fn refine_each(
    mat: &Mat,
    pts: &[Point2<f64>],
    rows: usize,
    cols: usize,
    max_move: f64,
) -> Result<Vec<Option<Point2<f64>>>> {
    let crit = subpix_criteria()?;
    (0..pts.len())
        .map(|i| {
            refine_one(
                mat,
                pts[i],
                local_spacing(pts, rows, cols, i),
                max_move,
                crit,
            )
        })
        .collect()
}

/// `cornerSubPix` of one corner; `None` when it moved more than `max_move` of `spacing`.
pub(super) fn refine_one(
    mat: &Mat,
    p: Point2<f64>,
    spacing: f64,
    max_move: f64,
    crit: TermCriteria,
) -> Result<Option<Point2<f64>>> {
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
    Ok(((q - p).norm() <= (max_move * spacing).max(1.5)).then_some(q))
}

pub(super) fn subpix_criteria() -> Result<TermCriteria> {
    Ok(TermCriteria::new(
        TermCriteria_Type::COUNT as i32 + TermCriteria_Type::EPS as i32,
        40,
        1e-3,
    )?)
}

/// Homography from four grid points `(col, row)` to their pixels.
pub(super) fn homography4(
    grid: &[(f64, f64); 4],
    px: &[Point2<f64>; 4],
) -> Option<nalgebra::Matrix3<f64>> {
    let mut a = nalgebra::SMatrix::<f64, 8, 8>::zeros();
    let mut b = nalgebra::SVector::<f64, 8>::zeros();
    for k in 0..4 {
        let ((x, y), (u, v)) = (grid[k], (px[k].x, px[k].y));
        a.row_mut(2 * k)
            .copy_from_slice(&[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]);
        a.row_mut(2 * k + 1)
            .copy_from_slice(&[0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]);
        b[2 * k] = u;
        b[2 * k + 1] = v;
    }
    let h = a.lu().solve(&b)?;
    Some(nalgebra::Matrix3::new(
        h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0,
    ))
}

/// Where corner `i` should be according to each grid cell (2x2 corners) next to it that does
/// not contain it: the cell's homography extrapolated by one square.
fn grid_predictions(pts: &[Point2<f64>], rows: usize, cols: usize, i: usize) -> Vec<Point2<f64>> {
    let (r, c) = ((i / cols) as i64, (i % cols) as i64);
    let mut out = Vec::new();
    for r0 in (r - 2).max(0)..=(r + 1).min(rows as i64 - 2) {
        for c0 in (c - 2).max(0)..=(c + 1).min(cols as i64 - 2) {
            if (r0..=r0 + 1).contains(&r) && (c0..=c0 + 1).contains(&c) {
                continue;
            }
            let cell = [(r0, c0), (r0, c0 + 1), (r0 + 1, c0), (r0 + 1, c0 + 1)];
            let grid = cell.map(|(y, x)| (x as f64, y as f64));
            let px = cell.map(|(y, x)| pts[y as usize * cols + x as usize]);
            if let Some(h) = homography4(&grid, &px) {
                let q = h * nalgebra::Vector3::new(c as f64, r as f64, 1.0);
                if q.z.abs() > 1e-12 {
                    out.push(Point2::new(q.x / q.z, q.y / q.z));
                }
            }
        }
    }
    out
}

/// A corner is inconsistent with the grid when every neighbouring cell predicts it more than
/// `tol` of the local spacing away.
const GRID_TOLERANCE: f64 = 0.25;

pub(super) fn grid_deviation(
    pts: &[Point2<f64>],
    rows: usize,
    cols: usize,
    i: usize,
) -> (f64, Option<Point2<f64>>) {
    let preds = grid_predictions(pts, rows, cols, i);
    let best = preds
        .iter()
        .min_by(|a, b| (**a - pts[i]).norm().total_cmp(&(**b - pts[i]).norm()));
    match best {
        Some(q) => (
            (q - pts[i]).norm() / local_spacing(pts, rows, cols, i),
            Some(*q),
        ),
        None => (0.0, None),
    }
}

/// Check every corner against its neighbours' cells: an inconsistent corner (a refinement
/// that caught another edge, or a detector's slip) is refined again from the place its
/// neighbours predict, and the new corner is kept when it agrees with the grid. Where it does
/// not (strong distortion can bend a board beyond the cells' reach), the corner stays.
pub(super) fn repair_grid(
    mat: &Mat,
    mut pts: Vec<Point2<f64>>,
    rows: usize,
    cols: usize,
) -> Result<Vec<Point2<f64>>> {
    if rows < 3 || cols < 3 {
        return Ok(pts);
    }
    let crit = subpix_criteria()?;
    for i in 0..pts.len() {
        let (dev, pred) = grid_deviation(&pts, rows, cols, i);
        let Some(pred) = pred.filter(|_| dev > GRID_TOLERANCE) else {
            continue;
        };
        let spacing = local_spacing(&pts, rows, cols, i);
        if let Some(again) = refine_one(mat, pred, spacing, 0.3, crit)? {
            let mut probe = pts.clone();
            probe[i] = again;
            if grid_deviation(&probe, rows, cols, i).0 <= GRID_TOLERANCE {
                pts = probe;
            }
        }
    }
    Ok(pts)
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
pub fn overlay(img: &GrayImage, det: Option<&Detection>) -> Result<Mat> {
    let mut colour = Mat::default();
    imgproc::cvt_color_def(&img.to_mat()?, &mut colour, imgproc::COLOR_GRAY2BGR)?;
    match det {
        Some(d) => {
            let size = Size::new(d.grid.1 as i32, d.grid.0 as i32);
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

/// Detect several different targets in one image: the one with the most corners first; each
/// board found is painted over (outer squares and margin included) before the next search, so
/// a smaller target is not found inside a larger one. Results are in the order given.
pub fn detect_boards(img: &GrayImage, targets: &[&Target]) -> Result<Vec<Option<Detection>>> {
    let mut order: Vec<usize> = (0..targets.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(targets[i].corner_count()));
    let mut work = img.clone();
    let mut out: Vec<Option<Detection>> = vec![None; targets.len()];
    for i in order {
        let t = targets[i];
        let Some(d) = detect_board(&work, t)? else {
            continue;
        };
        let (rows, cols) = (t.inner_corners.rows, t.inner_corners.cols);
        let c = |r: usize, k: usize| d.corners[r * cols + k];
        // Outer corners pushed out by just over one square: the checkered area, not the white
        // margin, which a board in front may overlap.
        let reach = 1.1;
        let quad = [
            (0, 0, -1.0, -1.0),
            (0, cols - 1, -1.0, 1.0),
            (rows - 1, cols - 1, 1.0, 1.0),
            (rows - 1, 0, 1.0, -1.0),
        ];
        let pts: Vector<opencv::core::Point> = quad
            .iter()
            .map(|&(r, k, sr, sk)| {
                let p = c(r, k);
                let along_col = if k + 1 < cols {
                    c(r, k + 1) - p
                } else {
                    p - c(r, k - 1)
                };
                let along_row = if r + 1 < rows {
                    c(r + 1, k) - p
                } else {
                    p - c(r - 1, k)
                };
                let q = p + along_col * (sk * reach) + along_row * (sr * reach);
                opencv::core::Point::new(q.x.round() as i32, q.y.round() as i32)
            })
            .collect();
        let mut m = work.to_mat()?;
        imgproc::fill_convex_poly(
            &mut m,
            &pts,
            opencv::core::Scalar::all(128.0),
            imgproc::LINE_8,
            0,
        )?;
        work = GrayImage::from_mat(&m)?;
        out[i] = Some(d);
    }
    Ok(out)
}
