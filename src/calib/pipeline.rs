//! From a folder of images to a calibrated camera file: reading, deduplication, detection
//! in parallel, calibration, and the outputs.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use rayon::prelude::*;
use serde::Serialize;

use super::intrinsics::{Intrinsics, IntrinsicsOptions, View, calibrate};
use super::second_look::{Missed, second_look};
use crate::camera::formats::{CameraMeta, Provenance};
use crate::imageio::{GrayImage, read_gray};
use crate::target::Target;
use crate::target::board_frame::{Trail, refine_with_trail};
use crate::target::detect::{Detection, Detector, GridMismatches, is_grid_mismatch, overlay};
use crate::target::part::detect_whole_or_part;

/// What happened to one input image.
#[derive(Debug, Clone, Serialize)]
pub struct ImageStatus {
    /// The image's (or moment's) name.
    pub image: String,
    /// `found`, `not_found` or `duplicate_of:<name>`; for the moments of a recording also
    /// `too_few_events` and `carry` (left out: [`super::event_frames::carries`]).
    pub status: String,
    /// The detector that found the board, where one did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detector: Option<Detector>,
    /// Rows and columns of inner corners found: the target's, or fewer for a part of the board.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grid: Option<[usize; 2]>,
    /// Found on the second look, through a first calibration ([`super::second_look`]).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub second_look: bool,
}

/// Detected views plus per-image status.
pub struct Detections {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// The views found, in input order.
    pub views: Vec<View>,
    /// What happened to every input.
    pub status: Vec<ImageStatus>,
    /// Where the time went.
    pub timings: Timings,
}

/// Wall-clock breakdown, seconds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Timings {
    /// Reading images or events.
    pub read_s: f64,
    /// Detecting corners.
    pub detect_s: f64,
    /// Calibrating.
    pub calibrate_s: f64,
    /// The first calibration and the second look ([`super::second_look`]), where one ran.
    pub second_look_s: f64,
}

/// Image files of a folder (png, jpg, jpeg, bmp, tif, tiff), sorted by name.
pub fn list_images(dir: &Path) -> std::result::Result<Vec<PathBuf>, crate::error::FileError> {
    use crate::error::{FileError, unsuitable};
    if dir.is_file() {
        return Err(unsuitable(
            dir,
            "a single image where a folder of several is needed; give the folder that holds the images",
        ));
    }
    let rd = std::fs::read_dir(dir).map_err(|e| FileError::unreadable(dir, e))?;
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
        log::warn!(
            "{}: skipped {} image(s) hmdkit wrote (*_report.png, *_corners.png), e.g. {}",
            dir.display(),
            ours.len(),
            file_name(&ours[0])
        );
    }
    if files.is_empty() {
        return Err(unsuitable(
            dir,
            "no images (png, jpg, bmp, tif) in this folder",
        ));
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

/// `d` with its corners fitted with the image's trail ([`refine_with_trail`]), the mix of
/// lag and high-pass fitted unless `mix` gives it; where the fit fails, the detector's corners
/// with a warning (one image's fit does not sink the run).
pub(crate) fn with_trail(
    img: &GrayImage,
    mut d: Detection,
    file: &Path,
    mix: Option<f64>,
) -> (Detection, Option<Trail>) {
    let (rows, cols) = d.grid;
    let (corners, trail) = match refine_with_trail(img, &d.corners, rows, cols, !d.is_part(), mix) {
        Ok(r) => r,
        Err(e) => {
            log::warn!("{}: trail fit failed ({e:#}); corners kept", file.display());
            return (d, None);
        }
    };
    match trail {
        Some(t) => log::debug!(
            "{}: trail ({:.3}, {:.3}) squares along the grid's columns and rows, mix {:.2} rad, blur {:.3} squares",
            file.display(),
            t.w[0],
            t.w[1],
            t.mix,
            t.sigma
        ),
        None => log::debug!(
            "{}: too few interior corners to fit a trail on; corners kept",
            file.display()
        ),
    }
    d.corners = corners;
    (d, trail)
}

/// A trail at least this long (squares per unit of the lag's time constant) tells the mix of
/// lag and high-pass apart; a shorter one fits any mix about as well.
const MIX_TRAIL_SQUARES: f64 = 0.05;

/// Whether `t` is long enough to tell the mix ([`MIX_TRAIL_SQUARES`]).
fn tells_mix(t: &Trail) -> bool {
    t.w[0].hypot(t.w[1]) >= MIX_TRAIL_SQUARES
}

/// How far (radians) one image's fitted mix may lie from the set's median before the image is
/// fitted again with the median's: one reconstruction made the whole set, and a single
/// frame's fit can settle on the other kind of trail (an oblique view near the rim, beside a
/// carry's ghost).
const MIX_OUTLIER_RAD: f64 = 0.3;

/// [`with_trail`] over a set of images, then again with the set's median mix for the images
/// whose own mix lies more than [`MIX_OUTLIER_RAD`] from it.
fn with_trails(
    images: &[GrayImage],
    files: &[PathBuf],
    found: Vec<std::result::Result<Option<Detection>, anyhow::Error>>,
    quiet: bool,
) -> Vec<std::result::Result<Option<Detection>, anyhow::Error>> {
    let boards = found.iter().filter(|r| matches!(r, Ok(Some(_)))).count();
    let pb = crate::util::progress(boards as u64, "trails", quiet);
    let first: Vec<_> = found
        .into_par_iter()
        .enumerate()
        .map(|(i, r)| match r {
            Ok(Some(d)) => {
                let raw = d.clone();
                let (d, t) = with_trail(&images[i], d, &files[i], None);
                pb.inc(1);
                (Ok(Some(d)), Some(raw), t)
            }
            r => (r, None, None),
        })
        .collect();
    pb.finish_and_clear();
    let mut mixes: Vec<f64> = first
        .iter()
        .filter_map(|(_, _, t)| *t)
        .filter(tells_mix)
        .map(|t| t.mix)
        .collect();
    if mixes.len() < 3 {
        return first.into_iter().map(|(r, _, _)| r).collect();
    }
    mixes.sort_by(f64::total_cmp);
    let median = mixes[mixes.len() / 2];
    log::debug!(
        "median mix of lag and high-pass over {} frames: {median:.2} rad",
        mixes.len()
    );
    first
        .into_par_iter()
        .enumerate()
        .map(|(i, (r, raw, t))| match (raw, t) {
            (Some(raw), Some(t)) if tells_mix(&t) && (t.mix - median).abs() > MIX_OUTLIER_RAD => {
                log::debug!(
                    "{}: mix {:.2} rad far from the set's {median:.2}: fitted again with it",
                    files[i].display(),
                    t.mix
                );
                Ok(Some(with_trail(&images[i], raw, &files[i], Some(median)).0))
            }
            _ => r,
        })
        .collect()
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// How [`detect_folder`] finds and refines boards.
#[derive(Debug, Clone, Copy, Default)]
pub struct FolderDetection {
    /// The largest part of a board where the whole is not found
    /// ([`crate::target::part::detect_board_or_part`]).
    pub parts: bool,
    /// The images are frames reconstructed from events of a sliding board: fit each corner
    /// with the trail the reconstruction leaves ([`refine_with_trail`]).
    pub trails: bool,
}

/// Read every image, check sizes, drop exact duplicates, detect the board in parallel, as
/// `how` says.
pub fn detect_folder(
    files: &[PathBuf],
    target: &Target,
    debug_dir: Option<&Path>,
    how: FolderDetection,
    quiet: bool,
) -> Result<Detections> {
    let t0 = std::time::Instant::now();
    let images: Vec<GrayImage> = files
        .par_iter()
        .map(|p| read_gray(p))
        .collect::<Result<_, _>>()?;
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
                detect_whole_or_part(im, target, how.parts)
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
    let found = if how.trails {
        with_trails(&images, files, found, quiet)
    } else {
        found
    };
    let distinct = duplicate_of.iter().filter(|d| d.is_none()).count();
    let mismatches = GridMismatches::default();
    let mut dets = Vec::with_capacity(found.len());
    let mut mismatch = vec![false; found.len()];
    for (i, r) in found.into_iter().enumerate() {
        let d = mismatches.skip(&files[i].display(), r)?;
        mismatch[i] = d.is_none();
        dets.push(d.flatten());
    }
    mismatches.fail_if_every_image(distinct)?;
    let detect_s = t1.elapsed().as_secs_f64();
    if let Some(dir) = debug_dir {
        for (i, im) in images.iter().enumerate() {
            let m = overlay(im, dets[i].as_ref())?;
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
                let found = (d.detector, [d.grid.0, d.grid.1]);
                let part = d
                    .is_part()
                    .then(|| target.corners_of_grid(d.grid.0, d.grid.1));
                views.push(View {
                    name: name.clone(),
                    corners_px: d.corners,
                    board_m: part,
                });
                ("found".to_string(), Some(found))
            }
            (None, None) if mismatch[i] => ("grid_mismatch".to_string(), None),
            (None, None) => ("not_found".to_string(), None),
        };
        status.push(ImageStatus {
            image: name,
            status: st,
            detector: det.map(|d| d.0),
            grid: det.map(|d| d.1),
            second_look: false,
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
            second_look_s: 0.0,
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
    let how = FolderDetection {
        parts: opts.board_parts,
        trails: opts.trail_fit,
    };
    let mut det = detect_folder(&files, target, debug_dir, how, quiet)?;
    // A few images are enough to tell a miscounted target.
    let count_hint = || {
        let sample: Vec<_> = files
            .iter()
            .take(3)
            .filter_map(|f| crate::imageio::read_gray(f).ok())
            .collect();
        crate::target::detect::count_hint(&sample, target)
    };
    // Parts add views to whole boards; parts alone are more often a target file that counts
    // more corners than the board has (the whole board then looks like a part).
    if !det.views.is_empty() && det.views.iter().all(|v| v.board_m.is_some()) {
        let largest = det
            .status
            .iter()
            .filter_map(|s| s.grid)
            .max_by_key(|g| g[0] * g[1])
            .unwrap_or_default();
        bail!(
            "{}: the {}x{} board '{}' was found whole in none of {} image(s), only parts of it \
             (in {}, the largest {}x{}); {}; parts are used beside views of the whole board",
            dir.display(),
            target.inner_corners.rows,
            target.inner_corners.cols,
            target.name,
            files.len(),
            det.views.len(),
            largest[0],
            largest[1],
            count_hint()
        );
    }
    if det.views.is_empty() {
        bail!(
            "{}: the {}x{} board '{}' was not found in any of {} image(s); {}",
            dir.display(),
            target.inner_corners.rows,
            target.inner_corners.cols,
            target.name,
            files.len(),
            count_hint()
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
    let missed: Vec<Missed> = det
        .status
        .iter()
        .enumerate()
        .filter(|(_, s)| s.status == "not_found")
        .map(|(index, _)| Missed::Image {
            index,
            path: files[index].clone(),
            trails: opts.trail_fit,
        })
        .collect();
    let first = look_again(&mut det, &missed, target, opts, dir)?;
    let cal = calibrate_detections(&mut det, target, opts, dir, first)?;
    Ok((det, cal))
}

/// With [`IntrinsicsOptions::second_look`] and anything `missed`, calibrate on the views found
/// and look again ([`second_look`]); the first calibration where that added no view (it is then
/// the final one), else `None`.
fn look_again(
    det: &mut Detections,
    missed: &[Missed],
    target: &Target,
    opts: &IntrinsicsOptions,
    source: &Path,
) -> Result<Option<Intrinsics>> {
    if !opts.second_look || missed.is_empty() {
        return Ok(None);
    }
    let t = std::time::Instant::now();
    let first = calibrate(
        &det.views,
        &target.corners_board(),
        det.width,
        det.height,
        opts,
    )
    .with_context(|| format!("{}: calibration failed", source.display()))?;
    let added = second_look(det, missed, target, &first, opts.board_parts)?;
    log::info!(
        "{}: the second look found {added} more board(s) in {} input(s) without one ({:.2} s)",
        source.display(),
        missed.len(),
        t.elapsed().as_secs_f64()
    );
    det.timings.second_look_s = t.elapsed().as_secs_f64();
    Ok((added == 0).then_some(first))
}

/// Calibrate the detected views (or take `done`, their calibration) and resample them for the
/// uncertainty ([`super::bootstrap`]); the time goes to `det.timings`. `source` names the
/// input in errors.
fn calibrate_detections(
    det: &mut Detections,
    target: &Target,
    opts: &IntrinsicsOptions,
    source: &Path,
    done: Option<Intrinsics>,
) -> Result<Intrinsics> {
    let t = std::time::Instant::now();
    let board = target.corners_board();
    let mut cal = match done {
        Some(c) => c,
        None => calibrate(&det.views, &board, det.width, det.height, opts)
            .with_context(|| format!("{}: calibration failed", source.display()))?,
    };
    cal.bootstrap =
        super::bootstrap::bootstrap(&cal, &det.views, &board, opts, opts.bootstrap_resamples, 1)?;
    det.timings.calibrate_s = t.elapsed().as_secs_f64();
    Ok(cal)
}

/// Fit statistics stored in the camera file.
#[derive(Debug, Serialize)]
pub struct FitStatistics<'a> {
    /// Mean reprojection error over the kept corners, pixels.
    pub mean_reprojection_error_px: f64,
    /// RMS reprojection error over the kept corners, pixels.
    pub rms_reprojection_error_px: f64,
    /// Largest reprojection error over the kept corners, pixels.
    pub max_reprojection_error_px: f64,
    /// Mean over every corner of the used views, outliers included, pixels.
    pub mean_reprojection_error_all_corners_px: f64,
    /// RMS over every corner of the used views, outliers included, pixels.
    pub rms_reprojection_error_all_corners_px: f64,
    /// Corners in the final solve.
    pub corners_used: usize,
    /// Corners rejected as outliers.
    pub corners_rejected: usize,
    /// Views in the final solve.
    pub views_used: usize,
    /// Largest error of the fitted inverse polynomial over the field of view, pixels.
    pub inverse_poly_max_error_px: f64,
    /// Standard deviations from `J'J`.
    pub std_dev: &'a super::intrinsics::IntrinsicsStd,
    /// The spread of calibrations on resampled views: the uncertainty to quote.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub std_dev_bootstrap: Option<&'a super::bootstrap::BootstrapStd>,
    /// The options the calibration ran with.
    pub options: &'a IntrinsicsOptions,
    /// Per-view figures.
    pub views: &'a [super::intrinsics::ViewReport],
    /// What happened to every input.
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
        std_dev_bootstrap: cal.bootstrap.as_ref(),
        options: opts,
        views: &cal.views,
        images: &det.status,
    };
    Ok(CameraMeta {
        fit: Some(serde_yaml_ng::to_value(&fit)?),
        provenance: Some(Provenance::hmdkit(source)),
    })
}

/// The most events [`read_recording`] holds (4.8 GB): a calibration session of a minute is a
/// few tens of millions.
pub const MAX_CALIBRATION_EVENTS: usize = 300_000_000;

/// A recording read whole into memory for calibration.
pub struct Recording {
    /// Every event, in file order.
    pub events: Vec<crate::events::Event>,
    /// Sensor size `(width, height)`, pixels.
    pub sensor: (u32, u32),
    /// Why the reader stopped early (a truncated or corrupt file), if it did.
    pub stopped: Option<String>,
    /// Reading and decoding, seconds.
    pub read_s: f64,
}

/// Read `path` (any format [`crate::events::open`] reads) into memory, time-sorted, inside the
/// sensor. The sensor size comes from the file, else `sensor`; with neither, an error asks for
/// `--sensor`.
pub fn read_recording(path: &Path, sensor: Option<(u32, u32)>, quiet: bool) -> Result<Recording> {
    let t0 = std::time::Instant::now();
    let mut src = crate::events::open(path)?;
    let Some(sensor) = src.sensor_size().or(sensor) else {
        bail!(
            "{}: the recording does not declare its sensor size; give it with --sensor WxH (e.g. --sensor 640x480)",
            path.display()
        );
    };
    let pb = crate::util::spinner("reading events", quiet);
    let mut events = Vec::new();
    let mut batch = Vec::new();
    while src.next_batch(&mut batch)? {
        events.extend(batch.drain(..).filter(|e| e.in_sensor(sensor)));
        pb.set_position(events.len() as u64);
        if events.len() > MAX_CALIBRATION_EVENTS {
            bail!(
                "{}: more than {MAX_CALIBRATION_EVENTS} events; calibration holds the recording in memory (16 bytes an event): give a recording of the calibration session alone",
                path.display()
            );
        }
    }
    pb.finish_and_clear();
    if !events.is_sorted_by_key(|e| e.t_us) {
        events.sort_by_key(|e| e.t_us);
    }
    Ok(Recording {
        events,
        sensor,
        stopped: src.stopped(),
        read_s: t0.elapsed().as_secs_f64(),
    })
}

/// Find the calibration moments of a recording, make a board image of each
/// ([`super::event_frames`]) and detect the board on it, in parallel. Views are named
/// `moment_NNN` (the image at the moment's reference time). Also returns the time spent on
/// moments and images, and the moments whose image showed no board, for the second look.
pub fn detect_recording(
    rec: &Recording,
    target: &Target,
    opts: &super::event_frames::EventFrameOptions,
    debug_dir: Option<&Path>,
    quiet: bool,
) -> Result<(
    Detections,
    Vec<super::event_frames::Moment>,
    f64,
    Vec<Missed>,
)> {
    use super::event_frames::{carries, find_moments, first_flow, reconstruct, reconstruct_from};
    let t0 = std::time::Instant::now();
    let moments = match &opts.slides {
        Some(s) => {
            let t0 = rec.events.first().map_or(0, |e| e.t_us);
            s.iter()
                .map(|(a, b)| (t0.saturating_add(*a), t0.saturating_add(*b)))
                .collect()
        }
        None => find_moments(&rec.events, opts),
    };
    let balance = super::event_frames::polarity_balance(&rec.events, rec.sensor);
    let segment_s = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();
    // Found moments are told apart first, from their first flow fit, so that no image is made
    // of a carry. Moments given by hand are the user's choice, and at rest (the floor board)
    // every moment is a move to a view.
    let classify = opts.slides.is_none() && !opts.at_rest && !opts.keep_carries;
    let passes = if classify { 2 } else { 1 };
    let pb = crate::util::progress(passes * moments.len() as u64, "reconstructing", quiet);
    let firsts: Vec<Option<super::event_frames::FirstFlow>> = if classify {
        moments
            .par_iter()
            .map(|m| {
                let f = first_flow(&rec.events, rec.sensor, *m, opts, Some(&balance));
                pb.inc(1);
                f
            })
            .collect::<Result<_>>()?
    } else {
        Vec::new()
    };
    for (k, f) in firsts.iter().enumerate() {
        if let Some(f) = f {
            log::debug!(
                "moment {k}: first flow {:.3} px/ms, {} events over {:.1} ms",
                f.speed_px_per_ms,
                f.events,
                2.0 * f.half_ms,
            );
        }
    }
    let carry = match classify {
        true => carries(
            &firsts
                .iter()
                .map(|f| f.as_ref().map(super::event_frames::motion_score))
                .collect::<Vec<_>>(),
        ),
        false => vec![false; moments.len()],
    };
    // Per moment, its images and the progress fraction each shows (one, at the middle,
    // unless the view is where the motion ends), and the time the view shows.
    type Made = Option<(Vec<(f64, super::event_frames::Frame)>, i64)>;
    let made: Vec<Made> = moments
        .par_iter()
        .enumerate()
        .map(|(k, m)| {
            if carry[k] {
                pb.inc(1);
                return Ok(None);
            }
            let one = |f: Option<super::event_frames::Frame>| {
                f.map(|f| {
                    let t = f.moment.t_ref_us;
                    (vec![(0.5, f)], t)
                })
            };
            let balance = Some(balance.as_slice());
            let r = if opts.at_rest {
                super::event_rest::slide_frames(&rec.events, rec.sensor, *m, opts, balance)
                    .map(|s| s.map(|s| (s.frames, s.t_rest_us)))
            } else if classify {
                match firsts[k].clone() {
                    Some(f) => {
                        reconstruct_from(&rec.events, rec.sensor, *m, opts, balance, f).map(one)
                    }
                    None => Ok(None),
                }
            } else {
                reconstruct(&rec.events, rec.sensor, *m, opts, balance).map(one)
            };
            pb.inc(1);
            r.map(|m| m.filter(|(frames, _)| !frames.is_empty()))
        })
        .collect::<Result<_>>()?;
    pb.finish_and_clear();
    let reconstruct_s = t1.elapsed().as_secs_f64();
    let t2 = std::time::Instant::now();
    let found: Vec<Option<Detection>> = made
        .par_iter()
        .map(|m| {
            let Some((frames, _)) = m else {
                return Ok(None);
            };
            let r = if opts.at_rest {
                super::event_rest::rest_corners(frames, target, opts.refine_on_events)
                    .map(|d| d.map(|(d, _)| d))
            } else {
                super::event_corners::detect_on_frame(
                    &frames[0].1,
                    target,
                    opts.parts,
                    opts.refine_on_events,
                )
            };
            match r {
                // A grid past the target's corners on one moment is that moment's failure.
                Err(e) if is_grid_mismatch(&e) => Ok(None),
                r => r,
            }
        })
        .collect::<Result<_>>()?;
    let detect_s = t2.elapsed().as_secs_f64();
    let mut views = Vec::new();
    let mut status = Vec::new();
    let mut kept = Vec::new();
    let mut missed = Vec::new();
    for (k, ((m, d), carry)) in made.into_iter().zip(found).zip(carry).enumerate() {
        let name = format!("moment_{k:03}");
        let look_again = d.is_none() && !opts.at_rest;
        if let (Some(dir), Some((frames, _))) = (debug_dir, &m) {
            for (at, f) in frames.iter().filter(|_| frames.len() > 1) {
                let p = dir.join(format!("{name}_at_{:02.0}.png", 100.0 * at));
                crate::imageio::write_png(&p, &f.image)?;
            }
            // The last image carries the view's corners (at rest: where they end).
            let f = &frames[frames.len() - 1].1;
            crate::imageio::write_png(&dir.join(format!("{name}.png")), &f.image)?;
            let o = overlay(&f.image, d.as_ref())?;
            crate::imageio::write_png_mat(&dir.join(format!("{name}_corners.png")), &o)?;
        }
        let st = match (&m, &d) {
            (None, _) if carry => "carry",
            (None, _) => "too_few_events",
            (Some(_), None) => "not_found",
            (Some(_), Some(_)) => "found",
        };
        status.push(ImageStatus {
            image: name.clone(),
            status: st.to_string(),
            detector: d.as_ref().map(|d| d.detector),
            grid: d.as_ref().map(|d| [d.grid.0, d.grid.1]),
            second_look: false,
        });
        if let Some(d) = d {
            let part = d
                .is_part()
                .then(|| target.corners_of_grid(d.grid.0, d.grid.1));
            views.push(View {
                name,
                corners_px: d.corners,
                board_m: part,
            });
        }
        // One entry per moment, aligned with `status`: the middle image's measures, at the
        // time the view shows.
        let (a, b) = moments[k];
        kept.push(match m {
            Some((mut frames, t_view)) => {
                let mut moment = frames[frames.len() / 2].1.moment.clone();
                moment.t_ref_us = t_view;
                // The image of a moment without a board goes on to the second look (moved,
                // not copied: most runs never look again).
                if look_again {
                    missed.push(Missed::Moment {
                        index: k,
                        frame: Box::new(frames.swap_remove(0).1),
                        refine_on_events: opts.refine_on_events,
                    });
                }
                moment
            }
            None => match firsts.get(k).and_then(Option::as_ref) {
                // A carry: what its first fit measured.
                Some(f) => f.moment((a, b)),
                None => super::event_frames::Moment {
                    t_start_us: a,
                    t_end_us: b,
                    t_ref_us: a + (b - a) / 2,
                    window_ms: 0.0,
                    events: 0,
                    flow_px_per_ms: [0.0; 2],
                    flow_affine: [0.0; 4],
                    shift_px: 0.0,
                },
            },
        });
    }
    Ok((
        Detections {
            width: rec.sensor.0,
            height: rec.sensor.1,
            views,
            status,
            timings: Timings {
                read_s: rec.read_s,
                detect_s,
                calibrate_s: 0.0,
                second_look_s: 0.0,
            },
        },
        kept,
        segment_s + reconstruct_s,
        missed,
    ))
}

/// Read a recording, find its moments and detect the board on their images
/// ([`detect_recording`]); [`calibrate_moments`] then calibrates.
pub fn detect_in_recording(
    path: &Path,
    sensor: Option<(u32, u32)>,
    target: &Target,
    frame_opts: &super::event_frames::EventFrameOptions,
    debug_dir: Option<&Path>,
    quiet: bool,
) -> Result<(Detections, RecordingReport)> {
    let rec = read_recording(path, sensor, quiet)?;
    if let Some(why) = &rec.stopped {
        log::warn!(
            "{}: the recording ends early ({why}); calibrating from the {} events read",
            path.display(),
            rec.events.len()
        );
    }
    if rec.events.is_empty() {
        bail!("{}: no events in the recording", path.display());
    }
    let (det, moments, reconstruct_s, missed) =
        detect_recording(&rec, target, frame_opts, debug_dir, quiet)?;
    let report = RecordingReport {
        first_t_us: rec.events[0].t_us,
        last_t_us: rec.events[rec.events.len() - 1].t_us,
        events: rec.events.len(),
        stopped: rec.stopped.clone(),
        reconstruct_s,
        moments,
        missed,
    };
    Ok((det, report))
}

/// Calibrate from the views [`detect_in_recording`] found; errors say what was missing.
pub fn calibrate_moments(
    path: &Path,
    det: &mut Detections,
    rec: &RecordingReport,
    target: &Target,
    opts: &IntrinsicsOptions,
) -> Result<Intrinsics> {
    let found = det.views.len();
    if rec.moments.is_empty() {
        bail!(
            "{}: no moment of motion found in {} events over {:.1} s (the board must be slid in view; --slides gives moments by hand)",
            path.display(),
            rec.events,
            (rec.last_t_us - rec.first_t_us) as f64 * 1e-6
        );
    }
    let carries = match det.status.iter().filter(|s| s.status == "carry").count() {
        0 => String::new(),
        n => format!(" ({n} of them carries between slides, left out: --keep-carries uses them)"),
    };
    if found == 0 {
        bail!(
            "{}: the {}x{} board '{}' was not found in any of the {} moment(s) of motion{carries}; check the target file, or look at the images --debug-dir writes",
            path.display(),
            target.inner_corners.rows,
            target.inner_corners.cols,
            target.name,
            rec.moments.len()
        );
    }
    if found < 3 {
        bail!(
            "{}: the board was found in only {found} of {} moment(s){carries}; at least 3 views are needed (slide the board in more places)",
            path.display(),
            rec.moments.len()
        );
    }
    let first = look_again(det, &rec.missed, target, opts, path)?;
    calibrate_detections(det, target, opts, path, first)
}

/// What calibrating from a recording saw.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingReport {
    /// The first and last event's time, microseconds (moments are printed from the first).
    pub first_t_us: i64,
    /// The last event's time, microseconds.
    pub last_t_us: i64,
    /// Events read.
    pub events: usize,
    /// Why the reader stopped early, if it did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stopped: Option<String>,
    /// Finding moments and making their images, seconds.
    pub reconstruct_s: f64,
    /// The moments found, in time order.
    pub moments: Vec<super::event_frames::Moment>,
    /// The moments whose image showed no board, for the second look of
    /// [`calibrate_moments`].
    #[serde(skip)]
    pub missed: Vec<Missed>,
}
