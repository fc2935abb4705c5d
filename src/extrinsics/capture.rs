//! A rig recording in EasyMocap layout, `images/<camera>/<frame>.<ext>` or
//! `videos/<camera>.<ext>`, and the head-board corners detected in every frame of every camera
//! (in parallel, with a progress bar).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use nalgebra::Point2;
use rayon::prelude::*;

use crate::camera::easymocap::RigCamera;
use crate::imageio::{GrayImage, VIDEO_EXTENSIONS, VideoReader, read_gray};
use crate::target::Target;
use crate::target::detect::{GridMismatches, Search, detect_board_with, search_scale_of};

/// Corners of one camera in one frame, in target order.
pub type Observation = (usize, Vec<Point2<f64>>);

/// Frame name, camera index, corners when the board was found.
type Found = (String, usize, Option<Vec<Point2<f64>>>);

/// The detections of a capture.
#[derive(Debug, Clone)]
pub struct CaptureCorners {
    /// Frame names, sorted: image file stems, or `%06d` frame numbers of videos.
    pub frames: Vec<String>,
    /// Per frame, the cameras (rig indices, ascending) that found the board, with its corners.
    pub observations: Vec<Vec<Observation>>,
    /// Images (or video frames) read.
    pub images: usize,
    /// Wall time of reading and detection, seconds.
    pub detect_s: f64,
}

/// How [`detect_capture`] searches.
#[derive(Debug, Clone)]
pub struct CaptureOptions {
    /// Search each frame first near the board of the camera's previous frame.
    pub roi: bool,
    /// No progress bar.
    pub quiet: bool,
}

impl Default for CaptureOptions {
    fn default() -> Self {
        Self {
            roi: true,
            quiet: true,
        }
    }
}

/// Where a capture's frames come from.
enum Source {
    /// Per camera, its image files.
    Images(Vec<Vec<PathBuf>>),
    /// Per camera, its video file (if any).
    Videos(Vec<Option<PathBuf>>),
}

fn source(dir: &Path, rig: &[RigCamera]) -> Result<Source> {
    let images = dir.join("images");
    if images.is_dir() {
        let mut files = Vec::new();
        for cam in rig {
            let d = images.join(&cam.name);
            files.push(if d.is_dir() {
                crate::calib::pipeline::list_images(&d)?
            } else {
                Vec::new()
            });
        }
        if files.iter().all(|f| f.is_empty()) {
            bail!(
                "{}: no camera folder of intri.yml's cameras ({}) holds any image",
                images.display(),
                names(rig)
            );
        }
        return Ok(Source::Images(files));
    }
    let videos = dir.join("videos");
    if videos.is_dir() {
        let files: Vec<Option<PathBuf>> = rig
            .iter()
            .map(|cam| {
                VIDEO_EXTENSIONS
                    .iter()
                    .map(|e| videos.join(format!("{}.{e}", cam.name)))
                    .find(|p| p.is_file())
            })
            .collect();
        if files.iter().all(Option::is_none) {
            bail!(
                "{}: no video named after intri.yml's cameras ({}), with extension {}",
                videos.display(),
                names(rig),
                VIDEO_EXTENSIONS.join("/")
            );
        }
        return Ok(Source::Videos(files));
    }
    bail!("{}: neither images/ nor videos/ folder", dir.display())
}

/// EasyMocap's own `intri.yml` holds `K_` and `dist_` only: give each camera without a size
/// (0x0) the size of its first image or video frame (every other frame is then checked
/// against it). Returns the names of the cameras so sized.
pub fn fill_missing_sizes(dir: &Path, rig: &mut [RigCamera]) -> Result<Vec<String>> {
    if rig
        .iter()
        .all(|c| c.camera.width > 0 && c.camera.height > 0)
    {
        return Ok(Vec::new());
    }
    let first: Vec<Option<(u32, u32)>> = match source(dir, rig)? {
        Source::Images(files) => files
            .iter()
            .map(|f| {
                f.first()
                    .map(|p| {
                        image::image_dimensions(p)
                            .with_context(|| format!("{}: cannot read the image", p.display()))
                    })
                    .transpose()
            })
            .collect::<Result<_>>()?,
        Source::Videos(files) => files
            .iter()
            .map(|f| match f {
                Some(p) => Ok(VideoReader::open(p)?
                    .next_frame()?
                    .map(|img| (img.width, img.height))),
                None => Ok(None),
            })
            .collect::<Result<_>>()?,
    };
    let mut sized = Vec::new();
    for (cam, size) in rig.iter_mut().zip(first) {
        if let (0, 0, Some((w, h))) = (cam.camera.width, cam.camera.height, size) {
            cam.camera.width = w;
            cam.camera.height = h;
            sized.push(cam.name.clone());
        }
    }
    Ok(sized)
}

fn names(rig: &[RigCamera]) -> String {
    rig.iter()
        .map(|c| c.name.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

fn stem(f: &Path) -> String {
    f.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The image must have the camera's size.
fn check_size(img: &GrayImage, cam: &RigCamera, what: &dyn Fn() -> String) -> Result<()> {
    if (img.width, img.height) != (cam.camera.width, cam.camera.height) {
        bail!(
            "{}: the image is {}x{} but camera {} in intri.yml is {}x{}",
            what(),
            img.width,
            img.height,
            cam.name,
            cam.camera.width,
            cam.camera.height
        );
    }
    Ok(())
}

/// Read the capture in `dir` (EasyMocap layout) and detect `target` in every frame of every
/// camera of `rig`.
pub fn detect_capture(
    dir: &Path,
    rig: &[RigCamera],
    target: &Target,
    opts: &CaptureOptions,
) -> Result<CaptureCorners> {
    let quiet = opts.quiet;
    let start = std::time::Instant::now();
    let mismatches = GridMismatches::default();
    // (frame name, camera, corners if found).
    let found: Vec<Found> = match source(dir, rig)? {
        Source::Images(files) => {
            // Runs of consecutive frames of one camera: sequential inside (each frame searched
            // near the board of the previous one), parallel across runs and cameras.
            let jobs: Vec<(usize, &[PathBuf])> = files
                .iter()
                .enumerate()
                .flat_map(|(ci, l)| l.chunks(RUN).map(move |run| (ci, run)))
                .collect();
            let total = files.iter().map(Vec::len).sum::<usize>();
            let pb = crate::util::progress(total as u64, "detecting", quiet);
            let out: Vec<Vec<_>> = jobs
                .par_iter()
                .map(|(ci, run)| {
                    let mut near = Near::new(opts.roi, &mismatches);
                    run.iter()
                        .map(|f| {
                            let img = read_gray(f)?;
                            let c =
                                near.detect(&img, &rig[*ci], &|| f.display().to_string(), target)?;
                            pb.inc(1);
                            Ok((stem(f), *ci, c))
                        })
                        .collect::<Result<Vec<_>>>()
                })
                .collect::<Result<_>>()?;
            pb.finish_and_clear();
            out.into_iter().flatten().collect()
        }
        Source::Videos(files) => {
            let pb = crate::util::progress(0, "detecting", quiet);
            let per_camera: Vec<Vec<_>> = files
                .par_iter()
                .enumerate()
                .filter_map(|(ci, f)| f.as_ref().map(|f| (ci, f)))
                .map(|(ci, f)| detect_video(f, ci, &rig[ci], target, (opts.roi, &mismatches), &pb))
                .collect::<Result<_>>()?;
            pb.finish_and_clear();
            per_camera.into_iter().flatten().collect()
        }
    };
    mismatches.fail_if_none_found(found.len(), found.iter().filter(|f| f.2.is_some()).count())?;
    let frames: Vec<String> = found
        .iter()
        .map(|f| f.0.clone())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let mut observations = vec![Vec::new(); frames.len()];
    let images = found.len();
    for (name, ci, corners) in found {
        if let Some(c) = corners {
            let k = frames.binary_search(&name).expect("frame listed");
            observations[k].push((ci, c));
        }
    }
    for o in &mut observations {
        o.sort_by_key(|x| x.0);
    }
    Ok(CaptureCorners {
        frames,
        observations,
        images,
        detect_s: start.elapsed().as_secs_f64(),
    })
}

/// Frames decoded and detected in order, each searched near the board of the previous one
/// (cameras run in parallel; memory holds one frame per camera).
fn detect_video(
    path: &Path,
    ci: usize,
    cam: &RigCamera,
    target: &Target,
    (roi, mismatches): (bool, &GridMismatches),
    pb: &indicatif::ProgressBar,
) -> Result<Vec<Found>> {
    let mut reader = VideoReader::open(path)?;
    let mut near = Near::new(roi, mismatches);
    let mut out = Vec::new();
    while let Some(img) = reader.next_frame()? {
        let k = reader.decoded() - 1;
        pb.inc_length(1);
        let what = || format!("{} frame {k}", path.display());
        out.push((
            format!("{k:06}"),
            ci,
            near.detect(&img, cam, &what, target)?,
        ));
        pb.inc(1);
    }
    Ok(out)
}

/// Frames per sequential run of one camera.
const RUN: usize = 16;

/// Detection that searches a frame first around the board of the previous frame of the same
/// camera (the board bounding box grown by [`ROI_GROWTH`] of its size on each side), and the
/// whole frame when it is not found there.
struct Near<'a> {
    enabled: bool,
    last: Option<Vec<Point2<f64>>>,
    /// Whether the previous frame (or none: the start of a run) had the board.
    seen_before: bool,
    mismatches: &'a GridMismatches,
}

/// Growth of the previous board's bounding box on each side, as a fraction of its size.
const ROI_GROWTH: f64 = 0.5;

impl<'a> Near<'a> {
    fn new(enabled: bool, mismatches: &'a GridMismatches) -> Self {
        Self {
            enabled,
            last: None,
            seen_before: true,
            mismatches,
        }
    }

    fn detect(
        &mut self,
        img: &GrayImage,
        cam: &RigCamera,
        what: &dyn Fn() -> String,
        target: &Target,
    ) -> Result<Option<Vec<Point2<f64>>>> {
        check_size(img, cam, what)?;
        if let Some(last) = self.last.as_ref().filter(|_| self.enabled) {
            let (x0, y0, crop) = crop_around(img, last);
            let search = Search {
                scale: Some(search_scale_of(img.width, img.height)),
                exhaustive: true,
            };
            let r = detect_board_with(&crop, target, &search);
            if r.as_ref()
                .is_err_and(crate::target::detect::is_grid_mismatch)
            {
                // The whole frame holds the same larger grid: one warning for the view.
                self.last = None;
                self.mismatches.skip(&what(), r)?;
                return Ok(None);
            }
            let r = r.with_context(what);
            if let Some(d) = r? {
                let c: Vec<Point2<f64>> = d
                    .corners
                    .iter()
                    .map(|p| Point2::new(p.x + x0 as f64, p.y + y0 as f64))
                    .collect();
                self.last = Some(c.clone());
                return Ok(Some(c));
            }
        }
        // After a frame without the board, the next is searched by the quick mode only: a
        // board out of a camera's view for a while costs a fraction of the exhaustive search.
        let search = Search {
            scale: None,
            exhaustive: !self.enabled || self.seen_before,
        };
        let c = self
            .mismatches
            .skip(&what(), detect_board_with(img, target, &search))?
            .flatten()
            .map(|d| d.corners);
        self.seen_before = c.is_some();
        self.last = c.clone();
        Ok(c)
    }
}

/// The crop of `img` around `corners` and its top-left pixel.
fn crop_around(img: &GrayImage, corners: &[Point2<f64>]) -> (u32, u32, GrayImage) {
    let (lo, hi) = crate::target::detect::bounding_box(corners);
    let grow = ROI_GROWTH * (hi.x - lo.x).max(hi.y - lo.y) + 16.0;
    let x0 = (lo.x - grow).floor().max(0.0) as u32;
    let y0 = (lo.y - grow).floor().max(0.0) as u32;
    let x1 = ((hi.x + grow).ceil() as u32).min(img.width);
    let y1 = ((hi.y + grow).ceil() as u32).min(img.height);
    let (w, h) = (x1.saturating_sub(x0), y1.saturating_sub(y0));
    (x0, y0, img.crop(x0, y0, w, h))
}
