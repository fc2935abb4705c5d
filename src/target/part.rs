//! Parts of a board: where no detector finds the whole board (a close-up that fills the
//! fisheye circle, a board past the image's edge), the largest rectangular part of it that
//! shows, for intrinsics.

use anyhow::Result;
use nalgebra::{Point2, Vector2};
use opencv::calib3d;
use opencv::core::{Point2f, Size, Vector};
use opencv::prelude::*;

use super::Target;
use super::detect::{
    Detection, Detector, GridContinues, bilinear, canonical_order, corner_contrast, detect_board,
    grid_deviation, grid_steps, homography4, is_checker_corner_in_grid, refine_each, refine_one,
    repair_grid, search_image, seed_opencv_rng, shows_something, subpix_criteria, to_full,
};
use crate::imageio::GrayImage;

/// The fewest corners a part of a board must show to be kept: its view adds a pose (six
/// unknowns) to the calibration, and the grid checks need 3x3 corners.
pub const MIN_PART_CORNERS: usize = 12;

/// [`detect_board`], or, where no detector finds the whole board, the largest rectangular part
/// of it: a board partly outside the image or beyond the lens's field of view, as close-ups
/// are. For intrinsics only, where a part is a smaller board of the same squares: which of
/// the board's corners a part starts at is unknown, so its corners come in the canonical order
/// of their own grid ([`Detection::grid`]) and no colour orientation is applied.
pub fn detect_board_or_part(img: &GrayImage, target: &Target) -> Result<Option<Detection>> {
    detect_whole_or_part(img, target, true)
}

/// [`detect_board_or_part`] where `parts` is set, else [`detect_board`] (whole boards only).
pub fn detect_whole_or_part(
    img: &GrayImage,
    target: &Target,
    parts: bool,
) -> Result<Option<Detection>> {
    if let Some(d) = detect_board(img, target)? {
        return Ok(Some(d));
    }
    if !parts {
        return Ok(None);
    }
    let mat = img.to_mat()?;
    let (small, scale) = search_image(&mat, None)?;
    let mut found = Vector::<Point2f>::new();
    let mut meta = Mat::default();
    seed_opencv_rng()?;
    let flags =
        calib3d::CALIB_CB_NORMALIZE_IMAGE | calib3d::CALIB_CB_EXHAUSTIVE | calib3d::CALIB_CB_LARGER;
    if !calib3d::find_chessboard_corners_sb_with_meta(
        &small,
        Size::new(3, 3),
        &mut found,
        flags,
        &mut meta,
    )? {
        log::debug!("part: SB finds no 3x3 seed");
        return Ok(None);
    }
    // The grid found: `meta` has one entry per corner, `found` lists them row by row. On real
    // images SB often returns its 3x3 seed only; growth below takes it further, and the
    // minimum applies to what it grew to.
    let (rows, cols) = (meta.rows().max(0) as usize, meta.cols().max(0) as usize);
    if rows < 3 || cols < 3 || rows * cols != found.len() {
        return Ok(None);
    }
    let (tr, tc) = (target.inner_corners.rows, target.inner_corners.cols);
    if !((rows <= tr && cols <= tc) || (rows <= tc && cols <= tr)) {
        return Err(GridContinues {
            target: target.name.clone(),
            rows: tr,
            cols: tc,
            side: "the grid found is larger than the target",
        }
        .into());
    }
    // Each of SB's corners refined as the growth refines new ones; where the refinement runs
    // off (SB's corner is more than a third of a square out, as on the foreshortened far rows
    // of a real board), the corner is not trusted and its line is cut like a margin corner's.
    let raw = to_full(&found, scale);
    let each = refine_each(&mat, &raw, rows, cols, 0.35)?;
    let trusted: Vec<bool> = each.iter().map(Option::is_some).collect();
    let refined = each
        .iter()
        .zip(&raw)
        .map(|(r, p)| r.unwrap_or(*p))
        .collect();
    let refined = repair_grid(&mat, refined, rows, cols)?;
    let fits = |r: usize, c: usize| (r <= tr && c <= tc) || (r <= tc && c <= tr);
    log::debug!(
        "part: SB's seed {rows}x{cols}, {} of its corners refined",
        trusted.iter().filter(|t| **t).count()
    );
    let Some(grid) = trim_and_grow(img, &mat, refined, &trusted, cols, fits)? else {
        return Ok(None);
    };
    let (rows, cols) = (grid.len(), grid[0].len());
    if rows * cols < MIN_PART_CORNERS {
        log::debug!("part {rows}x{cols}: fewer than {MIN_PART_CORNERS} corners");
        return Ok(None);
    }
    let pts: Vec<Point2<f64>> = grid.concat();
    Ok(Some(Detection {
        corners: canonical_order(&pts, rows, cols),
        detector: Detector::SbPart,
        grid: (rows, cols),
    }))
}

/// A side of a grid of corners, in corner order.
#[derive(Clone, Copy)]
enum Side {
    Top,
    Bottom,
    Left,
    Right,
}

/// A part's grid checked corner by corner and grown to what the image shows. Outer rows and
/// columns holding a corner that is no checker corner are cut (SB can take the board's outer
/// squares against the margin for a line of the grid, or put a corner past the image's edge;
/// a 3x3 seed may so come down to two lines, which growth can take back to three), and a grid
/// with such a corner inside is refused; then each side is extended by one line at a time
/// while every corner its neighbouring cells predict there is refined to a checker corner
/// inside the image (SB's own growth stops early on strongly curved boards), as long as the
/// grid `fits` the target; then a grid the image shows something beyond on every side is
/// refused (not cut off by the image or the fisheye's circle: a poor view of a whole board);
/// last, the wiring is checked
/// (no line of the board skipped, not along the diagonals, each corner where its cells
/// predict it). `None` when fewer than 3x3 corners remain, the grid is not cut off or the
/// wiring is wrong. `trusted`: per corner of `pts`, whether its refinement held. Rows of
/// corners, each of the same length.
fn trim_and_grow(
    img: &GrayImage,
    mat: &Mat,
    pts: Vec<Point2<f64>>,
    trusted: &[bool],
    cols: usize,
    fits: impl Fn(usize, usize) -> bool,
) -> Result<Option<Vec<Vec<Point2<f64>>>>> {
    let Some(contrast) = corner_contrast(img, &pts) else {
        return Ok(None);
    };
    let mut grid: Vec<Vec<Point2<f64>>> = pts.chunks(cols).map(<[_]>::to_vec).collect();
    let mut trusted: Vec<Vec<bool>> = trusted.chunks(cols).map(<[_]>::to_vec).collect();
    let shape = |g: &[Vec<Point2<f64>>]| (g.len(), g.first().map_or(0, Vec::len));
    loop {
        let (rows, cols) = shape(&grid);
        if rows < 2 || cols < 2 {
            log::debug!("part: trimmed below 2x2 (corners that are no checker corners)");
            return Ok(None);
        }
        let (flat, flat_trusted) = (grid.concat(), trusted.concat());
        let ok: Vec<bool> = (0..flat.len())
            .map(|i| {
                let (u, v) = grid_steps(&flat, rows, cols, i);
                flat_trusted[i] && is_checker_corner_in_grid(img, flat[i], u, v, contrast)
            })
            .collect();
        if ok.iter().all(|x| *x) {
            break;
        }
        let bad_row = |r: usize| (0..cols).filter(|&c| !ok[r * cols + c]).count();
        let bad_col = |c: usize| (0..rows).filter(|&r| !ok[r * cols + c]).count();
        let sides = [
            (bad_row(0), Side::Top),
            (bad_row(rows - 1), Side::Bottom),
            (bad_col(0), Side::Left),
            (bad_col(cols - 1), Side::Right),
        ];
        let (worst, side) = sides.into_iter().max_by_key(|s| s.0).expect("four sides");
        if worst == 0 {
            log::debug!("part {rows}x{cols}: an inner corner is no checker corner");
            return Ok(None);
        }
        cut(&mut grid, side);
        cut(&mut trusted, side);
    }
    let crit = subpix_criteria()?;
    loop {
        let mut grown = false;
        for side in [Side::Top, Side::Bottom, Side::Left, Side::Right] {
            let (rows, cols) = shape(&grid);
            let wider = matches!(side, Side::Left | Side::Right);
            if !fits(rows + usize::from(!wider), cols + usize::from(wider)) {
                continue;
            }
            let Some(line) = next_line(&grid, side, |q, sp, (u, v)| {
                if bilinear(img, q).is_none() {
                    return Ok(None);
                }
                Ok(refine_one(mat, q, sp, 0.35, crit)?
                    .filter(|p| bilinear(img, *p).is_some())
                    .filter(|p| is_checker_corner_in_grid(img, *p, u, v, contrast)))
            })?
            else {
                continue;
            };
            match side {
                Side::Top => grid.insert(0, line),
                Side::Bottom => grid.push(line),
                Side::Left => grid.iter_mut().zip(line).for_each(|(r, p)| r.insert(0, p)),
                Side::Right => grid.iter_mut().zip(line).for_each(|(r, p)| r.push(p)),
            }
            grown = true;
        }
        if !grown {
            break;
        }
    }
    // A part is a part because the board runs out of what the image shows: past the image's
    // edge or the fisheye's circle on at least one side. A board in full view found only in
    // part is a poor image (blur, trails), not a part.
    let cut_off = [Side::Top, Side::Bottom, Side::Left, Side::Right]
        .into_iter()
        .map(|side| {
            next_line(&grid, side, |q, _, (u, v)| {
                Ok(shows_something(img, q, u, v, contrast).then_some(q))
            })
            .map(|line| line.is_none())
        })
        .collect::<Result<Vec<bool>>>()?;
    if !cut_off.iter().any(|c| *c) {
        log::debug!("part {:?}: the board continues on every side", shape(&grid));
        return Ok(None);
    }
    // SB can wire a grid wrongly. A gap that skips a line of the board has checker corners
    // half-way across it: an outer one is cut, an inner one refuses the grid.
    let mid = |ps: &[Point2<f64>]| {
        Point2::from(ps.iter().map(|p| p.coords).sum::<nalgebra::Vector2<f64>>() / ps.len() as f64)
    };
    // Half-way between neighbours `a` and `b`, the true grid's step along them is half theirs;
    // `across` is the grid's step the other way.
    let skips = |a: Point2<f64>, b: Point2<f64>, across: Vector2<f64>| {
        is_checker_corner_in_grid(img, mid(&[a, b]), 0.5 * (b - a), across, contrast)
    };
    loop {
        let (rows, cols) = shape(&grid);
        if rows < 3 || cols < 3 {
            log::debug!("part: cut below 3x3 (a line of the board skipped)");
            return Ok(None);
        }
        let flat = grid.concat();
        let steps = |r: usize, c: usize| grid_steps(&flat, rows, cols, r * cols + c);
        let col_gap = (0..cols - 1).find(|&c| {
            2 * (0..rows)
                .filter(|&r| skips(grid[r][c], grid[r][c + 1], steps(r, c).1))
                .count()
                > rows
        });
        let row_gap = (0..rows - 1).find(|&r| {
            2 * (0..cols)
                .filter(|&c| skips(grid[r][c], grid[r + 1][c], steps(r, c).0))
                .count()
                > cols
        });
        let side = match (col_gap, row_gap) {
            (None, None) => break,
            (Some(0), _) => Side::Left,
            (Some(c), _) if c == cols - 2 => Side::Right,
            (None, Some(0)) => Side::Top,
            (None, Some(r)) if r == rows - 2 => Side::Bottom,
            _ => {
                log::debug!("part {rows}x{cols}: an inner line of the board is skipped");
                return Ok(None);
            }
        };
        cut(&mut grid, side);
    }
    // A grid along the squares' diagonals has a checker corner at the centre of each cell
    // (a true grid has a square's centre there); a row that turns into a column puts a
    // corner far from where the cells next to it predict it.
    let (rows, cols) = shape(&grid);
    let centres = (0..rows - 1)
        .flat_map(|r| (0..cols - 1).map(move |c| (r, c)))
        .filter(|&(r, c)| {
            let q = [
                grid[r][c],
                grid[r][c + 1],
                grid[r + 1][c],
                grid[r + 1][c + 1],
            ];
            // A diagonal grid's cell is a diamond of the board, its diagonals two squares.
            is_checker_corner_in_grid(
                img,
                mid(&q),
                0.5 * (q[3] - q[0]),
                0.5 * (q[2] - q[1]),
                contrast,
            )
        })
        .count();
    let flat = grid.concat();
    let worst = (0..flat.len())
        .map(|i| grid_deviation(&flat, rows, cols, i).0)
        .fold(0.0, f64::max);
    log::debug!(
        "part {rows}x{cols}: {centres} cell centres are corners; largest grid deviation {worst:.2} of the spacing"
    );
    if centres * 4 > (rows - 1) * (cols - 1) || worst > PART_GRID_TOLERANCE {
        return Ok(None);
    }
    Ok(Some(grid))
}

/// Remove the outer line of corners at `side`.
fn cut<T>(grid: &mut Vec<Vec<T>>, side: Side) {
    match side {
        Side::Top => {
            grid.remove(0);
        }
        Side::Bottom => {
            grid.pop();
        }
        Side::Left => grid.iter_mut().for_each(|r| {
            r.remove(0);
        }),
        Side::Right => grid.iter_mut().for_each(|r| {
            r.pop();
        }),
    }
}

/// The largest deviation (of the local spacing) of a part's corner from where the cells next
/// to it predict it: a grid wired wrongly misses by a square or more, a curved one by a
/// fraction.
const PART_GRID_TOLERANCE: f64 = 0.5;

/// The line of corners one step past `side` of `grid`, each predicted by the homography of
/// the cell next to it and accepted by `accept(prediction, local spacing, grid steps there)`,
/// which returns the corner found there; `None` when any corner of the line is refused.
fn next_line(
    grid: &[Vec<Point2<f64>>],
    side: Side,
    mut accept: impl FnMut(
        Point2<f64>,
        f64,
        (Vector2<f64>, Vector2<f64>),
    ) -> Result<Option<Point2<f64>>>,
) -> Result<Option<Vec<Point2<f64>>>> {
    let (rows, cols) = (grid.len(), grid[0].len());
    let along = match side {
        Side::Top | Side::Bottom => cols,
        Side::Left | Side::Right => rows,
    };
    let mut line = Vec::with_capacity(along);
    for k in 0..along {
        let k0 = k.min(along - 2);
        // The cell (r0, c0) and the grid position (column, row) of the corner to predict.
        let (r0, c0, at, edge) = match side {
            Side::Top => (0, k0, (k as f64, -1.0), (0, k)),
            Side::Bottom => (rows - 2, k0, (k as f64, rows as f64), (rows - 1, k)),
            Side::Left => (k0, 0, (-1.0, k as f64), (k, 0)),
            Side::Right => (k0, cols - 2, (cols as f64, k as f64), (k, cols - 1)),
        };
        let cell = [(r0, c0), (r0, c0 + 1), (r0 + 1, c0), (r0 + 1, c0 + 1)];
        let Some(h) = homography4(
            &cell.map(|(y, x)| (x as f64, y as f64)),
            &cell.map(|(y, x)| grid[y][x]),
        ) else {
            return Ok(None);
        };
        let map = |x: f64, y: f64| {
            let q = h * nalgebra::Vector3::new(x, y, 1.0);
            (q.z.abs() >= 1e-12).then(|| Point2::new(q.x / q.z, q.y / q.z))
        };
        let (Some(q), Some(l), Some(r), Some(t), Some(b)) = (
            map(at.0, at.1),
            map(at.0 - 0.5, at.1),
            map(at.0 + 0.5, at.1),
            map(at.0, at.1 - 0.5),
            map(at.0, at.1 + 0.5),
        ) else {
            return Ok(None);
        };
        // The shorter of the two steps: far rows of a tilted board are foreshortened, and a
        // refinement window sized by the longer one reaches the next corner.
        let (u, v) = (r - l, b - t);
        let spacing = (q - grid[edge.0][edge.1])
            .norm()
            .min(u.norm())
            .min(v.norm());
        match accept(q, spacing, (u, v))? {
            Some(p) => line.push(p),
            None => return Ok(None),
        }
    }
    Ok(Some(line))
}
