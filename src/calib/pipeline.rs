//! From a folder of images to a calibrated camera file: reading, deduplication, detection
//! in parallel, calibration, and the outputs.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use rayon::prelude::*;
use serde::Serialize;

use super::intrinsics::{Intrinsics, IntrinsicsOptions, View, calibrate};
use crate::camera::formats::{CameraMeta, Provenance};
use crate::imageio::{GrayImage, read_gray};
use crate::target::Target;
use crate::target::detect::{
    Detection, Detector, GridMismatches, detect_board, is_grid_mismatch, overlay,
};

/// What happened to one input image.
#[derive(Debug, Clone, Serialize)]
pub struct ImageStatus {
    pub image: String,
    /// `found`, `not_found` or `duplicate_of:<name>`.
    pub status: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detector: Option<Detector>,
}

/// Detected views plus per-image status.
pub struct Detections {
    pub width: u32,
    pub height: u32,
    pub views: Vec<View>,
    pub status: Vec<ImageStatus>,
    pub timings: Timings,
}

/// Wall-clock breakdown, seconds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Timings {
    pub read_s: f64,
    pub detect_s: f64,
    pub calibrate_s: f64,
}

/// Image files of a folder (png, jpg, jpeg, bmp, tif, tiff), sorted by name.
pub fn list_images(dir: &Path) -> Result<Vec<PathBuf>> {
    if dir.is_file() {
        bail!(
            "{}: a single image where a folder of several is needed; give the folder that holds the images",
            dir.display()
        );
    }
    let rd =
        std::fs::read_dir(dir).with_context(|| format!("{}: cannot read folder", dir.display()))?;
    let mut files: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(
                        e.to_ascii_lowercase().as_str(),
                        "png" | "jpg" | "jpeg" | "bmp" | "tif" | "tiff"
                    )
                })
        })
        .collect();
    files.sort();
    // hmdkit's own outputs written into the folder (a report beside `-o`, `--debug-dir`
    // overlays) are not views of the board.
    let (ours, files): (Vec<PathBuf>, Vec<PathBuf>) =
        files.into_iter().partition(|p| written_by_hmdkit(p));
    if !ours.is_empty() {
        eprintln!(
            "note: {}: skipped {} image(s) hmdkit wrote (*_report.png, *_corners.png), e.g. {}",
            dir.display(),
            ours.len(),
            file_name(&ours[0])
        );
    }
    if files.is_empty() {
        bail!(
            "{}: no images (png, jpg, bmp, tif) in this folder",
            dir.display()
        );
    }
    Ok(files)
}

/// Whether `p` is named as hmdkit names its calibration report (`<out>_report.png`) and its
/// detection overlays (`<image>_corners.png`).
fn written_by_hmdkit(p: &Path) -> bool {
    p.extension().is_some_and(|e| e == "png")
        && p.file_stem()
            .and_then(|s| s.to_str())
            .is_some_and(|s| s.ends_with("_report") || s.ends_with("_corners"))
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Read every image, check sizes, drop exact duplicates, detect the board in parallel.
pub fn detect_folder(
    files: &[PathBuf],
    target: &Target,
    debug_dir: Option<&Path>,
    quiet: bool,
) -> Result<Detections> {
    let t0 = std::time::Instant::now();
    let images: Vec<GrayImage> = files
        .par_iter()
        .map(|p| read_gray(p))
        .collect::<Result<_>>()?;
    let (w, h) = (images[0].width, images[0].height);
    for (p, im) in files.iter().zip(&images) {
        if (im.width, im.height) != (w, h) {
            bail!(
                "{}: image is {}x{}, but {} is {w}x{h}: all images must have one size",
                p.display(),
                im.width,
                im.height,
                files[0].display()
            );
        }
    }
    let mut seen: HashMap<&[u8], usize> = HashMap::new();
    let mut duplicate_of = vec![None; images.len()];
    for (i, im) in images.iter().enumerate() {
        if let Some(&j) = seen.get(im.data.as_slice()) {
            duplicate_of[i] = Some(j);
        } else {
            seen.insert(&im.data, i);
        }
    }
    let read_s = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();
    let pb = crate::util::progress(images.len() as u64, "detecting", quiet);
    // Per image: the detection, or (Err) a grid running past the target's corners, which
    // skips that image unless every image shows it (then the target file is wrong).
    let found: Vec<std::result::Result<Option<Detection>, anyhow::Error>> = images
        .par_iter()
        .enumerate()
        .map(|(i, im)| {
            let r = if duplicate_of[i].is_some() {
                Ok(None)
            } else {
                detect_board(im, target)
            };
            pb.inc(1);
            match r {
                Err(e) if is_grid_mismatch(&e) => Ok(Err(e)),
                r => r
                    .map(Ok)
                    .with_context(|| format!("{}: detection failed", files[i].display())),
            }
        })
        .collect::<Result<_>>()?;
    pb.finish_and_clear();
    let distinct = duplicate_of.iter().filter(|d| d.is_none()).count();
    let mut mismatches = GridMismatches::default();
    let mut dets = Vec::with_capacity(found.len());
    let mut mismatch = vec![false; found.len()];
    for (i, r) in found.into_iter().enumerate() {
        let d = mismatches.skip(&files[i], r)?;
        mismatch[i] = d.is_none();
        dets.push(d.flatten());
    }
    mismatches.fail_if_every_image(distinct)?;
    let detect_s = t1.elapsed().as_secs_f64();
    if let Some(dir) = debug_dir {
        for (i, im) in images.iter().enumerate() {
            let m = overlay(im, target, dets[i].as_ref())?;
            let stem = files[i]
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            crate::imageio::write_png_mat(&dir.join(format!("{stem}_corners.png")), &m)?;
        }
    }
    let mut views = Vec::new();
    let mut status = Vec::new();
    for (i, d) in dets.into_iter().enumerate() {
        let name = file_name(&files[i]);
        let (st, det) = match (duplicate_of[i], d) {
            (Some(j), _) => (format!("duplicate_of:{}", file_name(&files[j])), None),
            (None, Some(d)) => {
                let det = d.detector;
                views.push(View {
                    name: name.clone(),
                    corners_px: d.corners,
                });
                ("found".to_string(), Some(det))
            }
            (None, None) if mismatch[i] => ("grid_mismatch".to_string(), None),
            (None, None) => ("not_found".to_string(), None),
        };
        status.push(ImageStatus {
            image: name,
            status: st,
            detector: det,
        });
    }
    Ok(Detections {
        width: w,
        height: h,
        views,
        status,
        timings: Timings {
            read_s,
            detect_s,
            calibrate_s: 0.0,
        },
    })
}

/// Detect and calibrate a folder of images.
pub fn calibrate_folder(
    dir: &Path,
    target: &Target,
    opts: &IntrinsicsOptions,
    debug_dir: Option<&Path>,
    quiet: bool,
) -> Result<(Detections, Intrinsics)> {
    let files = list_images(dir)?;
    let mut det = detect_folder(&files, target, debug_dir, quiet)?;
    if det.views.is_empty() {
        // A few images are enough to tell a miscounted target.
        let sample: Vec<_> = files
            .iter()
            .take(3)
            .filter_map(|f| crate::imageio::read_gray(f).ok())
            .collect();
        bail!(
            "{}: the {}x{} board '{}' was not found in any of {} image(s); {}",
            dir.display(),
            target.inner_corners.rows,
            target.inner_corners.cols,
            target.name,
            files.len(),
            crate::target::detect::count_hint(&sample, target)
        );
    }
    if det.views.len() < 3 {
        bail!(
            "{}: the board was found in only {} image(s) ({}); at least 3 views are needed",
            dir.display(),
            det.views.len(),
            det.views
                .iter()
                .map(|v| v.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let t = std::time::Instant::now();
    let board = target.corners_board();
    let cal = calibrate(&det.views, &board, det.width, det.height, opts)
        .with_context(|| format!("{}: calibration failed", dir.display()))?;
    det.timings.calibrate_s = t.elapsed().as_secs_f64();
    Ok((det, cal))
}

/// Fit statistics stored in the camera file.
#[derive(Debug, Serialize)]
pub struct FitStatistics<'a> {
    pub mean_reprojection_error_px: f64,
    pub rms_reprojection_error_px: f64,
    pub max_reprojection_error_px: f64,
    pub mean_reprojection_error_all_corners_px: f64,
    pub rms_reprojection_error_all_corners_px: f64,
    pub corners_used: usize,
    pub corners_rejected: usize,
    pub views_used: usize,
    pub inverse_poly_max_error_px: f64,
    pub std_dev: &'a super::intrinsics::IntrinsicsStd,
    pub options: &'a IntrinsicsOptions,
    pub views: &'a [super::intrinsics::ViewReport],
    pub images: &'a [ImageStatus],
}

/// Metadata (fit statistics and provenance) for writing a calibrated camera.
pub fn camera_meta(
    det: &Detections,
    cal: &Intrinsics,
    opts: &IntrinsicsOptions,
    source: &str,
) -> Result<CameraMeta> {
    let fit = FitStatistics {
        mean_reprojection_error_px: cal.mean_error_px,
        rms_reprojection_error_px: cal.rms_error_px,
        max_reprojection_error_px: cal.max_error_px,
        mean_reprojection_error_all_corners_px: cal.mean_error_all_px,
        rms_reprojection_error_all_corners_px: cal.rms_error_all_px,
        corners_used: cal.corners_used,
        corners_rejected: cal.corners_rejected,
        views_used: cal.views.iter().filter(|v| v.used).count(),
        inverse_poly_max_error_px: cal.inverse_poly_max_error_px,
        std_dev: &cal.std,
        options: opts,
        views: &cal.views,
        images: &det.status,
    };
    Ok(CameraMeta {
        fit: Some(serde_yaml_ng::to_value(&fit)?),
        provenance: Some(Provenance::hmdkit(source)),
    })
}
