//! A second look for boards the detectors missed on the fisheye image, through a first model.
//!
//! OpenCV's detectors expect the lines of a board to be straight. Near the rim of a 190 deg
//! lens they bend and the squares are squeezed, and on images reconstructed from events the
//! squares' corners are soft besides: boards a person sees plainly are missed. Once the views
//! that were found give a first calibration, each textured region of an image without a board
//! is resampled as a pinhole camera looking at it, where the board's lines are straight
//! again; the corners found there are mapped back through the same model and refined on the
//! fisheye image itself, so the first model only guides the search, it does not place the
//! corners.

use anyhow::Result;
use nalgebra::{Point2, Vector3};
use opencv::core::{Mat, Point, Size};
use opencv::imgproc;
use opencv::prelude::*;

use super::Target;
use super::detect::{
    Detection, canonical_order, is_grid_mismatch, orient_by_colour, refine_subpix, repair_grid,
};
use crate::camera::CameraModel;
use crate::camera::views::PinholeLook;
use crate::imageio::{GrayImage, remap_with_fill};

/// Side of the square view the detectors search, pixels: about twice the fisheye's scale at a
/// board of 50 deg, so that squares of 8-10 fisheye pixels get about 20.
const VIEW_SIZE: u32 = 480;

/// Regions smaller than this many pixels hold no board a detector could find.
const MIN_REGION_PX: i32 = 300;

/// One connected region of high local contrast.
#[derive(Debug, Clone)]
pub struct Region {
    /// Its centroid, pixels.
    pub centre_px: Point2<f64>,
    /// Its area, pixels.
    pub area_px: usize,
    /// Every third of its pixels in each direction (for its extent).
    pub samples_px: Vec<Point2<f64>>,
}

/// Where an image holds texture, largest first (at most `max_regions`): its connected regions
/// whose local contrast (mean absolute deviation from a 6 px blur, over 9 x 9 pixels) exceeds
/// a third of the image's strongest (99.5th percentile), closed over gaps of a few pixels so
/// that a board's squares join into one region.
pub fn textured_regions(img: &GrayImage, max_regions: usize) -> Result<Vec<Region>> {
    let src = img.to_mat()?;
    let mut f = Mat::default();
    src.convert_to(&mut f, opencv::core::CV_32F, 1.0, 0.0)?;
    let mut blurred = Mat::default();
    imgproc::gaussian_blur(
        &f,
        &mut blurred,
        Size::new(0, 0),
        6.0,
        6.0,
        opencv::core::BORDER_REFLECT,
    )?;
    let mut diff = Mat::default();
    opencv::core::absdiff(&f, &blurred, &mut diff)?;
    let mut contrast = Mat::default();
    imgproc::box_filter(
        &diff,
        &mut contrast,
        -1,
        Size::new(9, 9),
        Point::new(-1, -1),
        true,
        opencv::core::BORDER_REFLECT,
    )?;
    let values = contrast.data_typed::<f32>()?;
    let mut sorted: Vec<f32> = values.iter().step_by(7).copied().collect();
    if sorted.is_empty() {
        return Ok(Vec::new());
    }
    sorted.sort_by(f32::total_cmp);
    let strong = sorted[(sorted.len() as f64 * 0.995) as usize..][0];
    let median = sorted[sorted.len() / 2];
    let threshold = (strong / 3.0).max(3.0 * median);
    if threshold <= 0.0 {
        return Ok(Vec::new());
    }
    let mask: Vec<u8> = values
        .iter()
        .map(|&c| if c > threshold { 255 } else { 0 })
        .collect();
    let mask =
        Mat::new_rows_cols_with_data(img.height as i32, img.width as i32, &mask)?.try_clone()?;
    let kernel = imgproc::get_structuring_element_def(imgproc::MORPH_ELLIPSE, Size::new(9, 9))?;
    let mut closed = Mat::default();
    imgproc::morphology_ex_def(&mask, &mut closed, imgproc::MORPH_CLOSE, &kernel)?;
    let (mut labels, mut stats, mut centroids) = (Mat::default(), Mat::default(), Mat::default());
    let n = imgproc::connected_components_with_stats(
        &closed,
        &mut labels,
        &mut stats,
        &mut centroids,
        8,
        opencv::core::CV_32S,
    )?;
    let mut found: Vec<(i32, i32)> = (1..n)
        .map(|k| Ok((k, *stats.at_2d::<i32>(k, imgproc::CC_STAT_AREA)?)))
        .collect::<Result<Vec<_>>>()?
        .into_iter()
        .filter(|&(_, a)| a >= MIN_REGION_PX)
        .collect();
    found.sort_by_key(|&(k, a)| (std::cmp::Reverse(a), k));
    found.truncate(max_regions);
    let labels = labels.data_typed::<i32>()?;
    let w = img.width as usize;
    found
        .into_iter()
        .map(|(k, area)| {
            let samples_px = labels
                .iter()
                .enumerate()
                .filter(|&(i, &l)| l == k && (i % w).is_multiple_of(3) && (i / w).is_multiple_of(3))
                .map(|(i, _)| Point2::new((i % w) as f64, (i / w) as f64))
                .collect();
            Ok(Region {
                centre_px: Point2::new(
                    *centroids.at_2d::<f64>(k, 0)?,
                    *centroids.at_2d::<f64>(k, 1)?,
                ),
                area_px: area as usize,
                samples_px,
            })
        })
        .collect()
}

/// The pinhole view that looks at `region` through `cam`: along the ray of its centroid, with
/// a field `scale` times the region's angular extent (30 to 120 deg). `None` where the
/// centroid has no ray.
pub fn look_at(region: &Region, cam: &dyn CameraModel, scale: f64) -> Option<PinholeLook> {
    let centre: Vector3<f64> = cam.unproject(&region.centre_px)?;
    let half = region
        .samples_px
        .iter()
        .filter_map(|p| cam.unproject(p))
        .map(|r| r.angle(&centre))
        .fold(0.0f64, f64::max);
    let fov_deg = (scale * 2.0 * half.to_degrees()).clamp(30.0, 120.0);
    Some(PinholeLook::along(&centre, fov_deg, VIEW_SIZE))
}

/// The board (or, with `parts`, the largest part of it) on pinhole views of `img`'s textured
/// regions through `cam` ([`look_at`]), its corners mapped back to `img` and refined there
/// (`cornerSubPix`, then each corner its neighbours contradict refined again), in the
/// canonical order (and, for a whole board that a half turn does not map onto itself, the
/// colour's). `None` where no view shows it.
pub fn detect_through_model(
    img: &GrayImage,
    target: &Target,
    cam: &dyn CameraModel,
    parts: bool,
) -> Result<Option<Detection>> {
    let fill = median_grey(img);
    let mat = img.to_mat()?;
    for region in textured_regions(img, 2)? {
        let Some((look, d)) = detect_on_views(img, &region, target, cam, parts, fill)? else {
            continue;
        };
        let Some(coarse) = d
            .corners
            .iter()
            .map(|p| look.to_camera_px(cam, p).filter(|q| cam.in_image(q)))
            .collect::<Option<Vec<_>>>()
        else {
            continue;
        };
        let (rows, cols) = d.grid;
        log::debug!(
            "second look at the region of {} px around ({:.0}, {:.0}): {rows}x{cols} corners",
            region.area_px,
            region.centre_px.x,
            region.centre_px.y
        );
        let refined = refine_subpix(&mat, &coarse, rows, cols, 0.3)?;
        let refined = repair_grid(&mat, refined, rows, cols)?;
        let mut corners = canonical_order(&refined, rows, cols);
        if !d.is_part() && !target.is_half_turn_symmetric() {
            corners = orient_by_colour(img, &corners, cols);
        }
        return Ok(Some(Detection {
            corners,
            detector: d.detector,
            grid: d.grid,
        }));
    }
    Ok(None)
}

/// Fields of the views tried on a region, in multiples of its angular extent: the detectors
/// find a board more often with a margin around it, and a second field where the first
/// fails (measured on simulated event sessions, docs/benchmarks.md).
const VIEW_FIELDS: [f64; 2] = [1.3, 1.7];

/// The first of [`VIEW_FIELDS`]'s views of `region` that shows the board, with what it shows.
fn detect_on_views(
    img: &GrayImage,
    region: &Region,
    target: &Target,
    cam: &dyn CameraModel,
    parts: bool,
    fill: u8,
) -> Result<Option<(PinholeLook, Detection)>> {
    for scale in VIEW_FIELDS {
        let Some(look) = look_at(region, cam, scale) else {
            return Ok(None);
        };
        let view = remap_with_fill(img, &look.map(cam), fill)?;
        match super::part::detect_whole_or_part(&view, target, parts) {
            Ok(Some(d)) => return Ok(Some((look, d))),
            Ok(None) => {}
            // A grid past the target's corners on one view is that view's failure.
            Err(e) if is_grid_mismatch(&e) => {}
            Err(e) => return Err(e),
        }
        log::debug!(
            "second look: no board on the view of {:.0} deg across the region of {} px around ({:.0}, {:.0})",
            2.0 * (0.5 * VIEW_SIZE as f64 / look.f_px).atan().to_degrees(),
            region.area_px,
            region.centre_px.x,
            region.centre_px.y
        );
    }
    Ok(None)
}

/// The median grey level of an image.
fn median_grey(img: &GrayImage) -> u8 {
    let mut hist = [0usize; 256];
    for &g in &img.data {
        hist[g as usize] += 1;
    }
    let half = img.data.len() / 2;
    let mut seen = 0;
    for (g, n) in hist.iter().enumerate() {
        seen += n;
        if seen > half {
            return g as u8;
        }
    }
    0
}
