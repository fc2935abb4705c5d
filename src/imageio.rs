//! Grey images: reading, PNG writing and remapping through OpenCV.

use std::path::Path;

use anyhow::{Context, Result, ensure};
use opencv::core::{Mat, Scalar, Size, Vector};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};

use crate::camera::views::ViewMap;

/// An 8-bit grey image, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Grey levels, row-major.
    pub data: Vec<u8>,
}

impl GrayImage {
    /// OpenCV view of the pixels (a copy).
    pub fn to_mat(&self) -> Result<Mat> {
        let m = Mat::new_rows_cols_with_data(self.height as i32, self.width as i32, &self.data)?;
        Ok(m.try_clone()?)
    }

    /// From a single-channel 8-bit OpenCV matrix.
    pub fn from_mat(m: &Mat) -> Result<Self> {
        ensure!(
            m.typ() == opencv::core::CV_8UC1,
            "expected an 8-bit grey image"
        );
        let m = if m.is_continuous() {
            m.try_clone()?
        } else {
            m.clone()
        };
        Ok(Self {
            width: m.cols() as u32,
            height: m.rows() as u32,
            data: m.data_bytes()?.to_vec(),
        })
    }

    /// From intensities in `[0, 1]` (clamped, rounded).
    pub fn from_unit_f32(width: u32, height: u32, v: &[f32]) -> Self {
        Self {
            width,
            height,
            data: v
                .iter()
                .map(|x| (x.clamp(0.0, 1.0) * 255.0).round() as u8)
                .collect(),
        }
    }

    /// The `width x height` part whose top-left pixel is `(x0, y0)`, clipped to the image.
    pub fn crop(&self, x0: u32, y0: u32, width: u32, height: u32) -> Self {
        let x0 = x0.min(self.width);
        let y0 = y0.min(self.height);
        let (w, h) = (width.min(self.width - x0), height.min(self.height - y0));
        let mut data = Vec::with_capacity((w * h) as usize);
        for y in y0..y0 + h {
            let at = (y * self.width + x0) as usize;
            data.extend_from_slice(&self.data[at..at + w as usize]);
        }
        Self {
            width: w,
            height: h,
            data,
        }
    }
}

/// Read an image file as grey (PNG, JPEG, BMP, TIFF); names the file in every error.
pub fn read_gray(path: &Path) -> Result<GrayImage, crate::error::FileError> {
    use crate::error::FileError;
    let reader = image::ImageReader::open(path)
        .map_err(|e| FileError::unreadable(path, e))?
        .with_guessed_format()
        .map_err(|e| FileError::unreadable(path, e))?;
    let img = reader.decode().map_err(|e| {
        FileError::invalid(
            path,
            "not a readable image (corrupt or unsupported format)",
            e,
        )
    })?;
    let g = img.to_luma8();
    Ok(GrayImage {
        width: g.width(),
        height: g.height(),
        data: g.into_raw(),
    })
}

/// Video file extensions the capture readers look for.
pub const VIDEO_EXTENSIONS: [&str; 5] = ["mp4", "avi", "mkv", "mov", "webm"];

/// Grey frames of a video file in decoding order (OpenCV videoio, FFmpeg backend).
pub struct VideoReader {
    capture: opencv::videoio::VideoCapture,
    path: std::path::PathBuf,
    decoded: usize,
}

impl VideoReader {
    /// Open a video; a file that cannot be opened or whose first frame cannot be decoded is an
    /// error naming the file.
    pub fn open(path: &Path) -> std::result::Result<Self, crate::error::FileError> {
        use crate::error::FileError;
        use opencv::videoio::{CAP_FFMPEG, VideoCapture};
        if !path.is_file() {
            let e = std::io::Error::new(std::io::ErrorKind::NotFound, "no such video file");
            return Err(FileError::unreadable(path, e));
        }
        // FFmpeg only: with CAP_ANY, a file FFmpeg rejects falls through to GStreamer, which
        // crashed (SIGSEGV) when two such files were opened at once on rayon's threads.
        let not_video = "cannot decode the video (not a video file, or a codec FFmpeg lacks)";
        let capture = VideoCapture::from_file(path, CAP_FFMPEG)
            .map_err(|e| FileError::invalid(path, not_video, e))?;
        if !capture.is_opened().unwrap_or(false) {
            return Err(FileError::invalid(path, not_video, "FFmpeg cannot open it"));
        }
        Ok(Self {
            capture,
            path: path.to_path_buf(),
            decoded: 0,
        })
    }

    /// The next frame, `None` at the end. A video that yields no frame at all is an error.
    pub fn next_frame(&mut self) -> Result<Option<GrayImage>> {
        let mut m = Mat::default();
        let ok = self
            .capture
            .read(&mut m)
            .with_context(|| format!("{}: decoding failed", self.path.display()))?;
        if !ok || m.empty() {
            ensure!(
                self.decoded > 0,
                "{}: cannot decode the video (no frame could be read)",
                self.path.display()
            );
            return Ok(None);
        }
        let grey = if m.channels() == 1 {
            m
        } else {
            let mut g = Mat::default();
            imgproc::cvt_color_def(&m, &mut g, imgproc::COLOR_BGR2GRAY)?;
            g
        };
        self.decoded += 1;
        Ok(Some(GrayImage::from_mat(&grey)?))
    }

    /// Frames decoded so far.
    pub fn decoded(&self) -> usize {
        self.decoded
    }
}

/// Write grey frames as a Motion-JPEG AVI (for tests and synthetic captures).
pub fn write_mjpeg_avi(path: &Path, frames: &[GrayImage], fps: f64) -> Result<()> {
    use opencv::videoio::{VideoWriter, VideoWriterTrait};
    let Some(first) = frames.first() else {
        anyhow::bail!("{}: no frames to write", path.display());
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create folder", dir.display()))?;
    }
    // Written beside the target and renamed, so that no half-written video is left behind.
    let tmp = path.with_extension("part.avi");
    let fourcc = VideoWriter::fourcc('M', 'J', 'P', 'G')?;
    let size = Size::new(first.width as i32, first.height as i32);
    let mut w = VideoWriter::new(&tmp, fourcc, fps, size, false)?;
    ensure!(
        w.is_opened()?,
        "{}: OpenCV cannot write MJPG video",
        path.display()
    );
    // Highest JPEG quality: the frames are test inputs for sub-pixel detection.
    w.set(opencv::videoio::VIDEOWRITER_PROP_QUALITY, 100.0)?;
    for f in frames {
        w.write(&f.to_mat()?)?;
    }
    w.release()?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("{}: cannot rename into place", path.display()))?;
    Ok(())
}

/// Encode an OpenCV matrix as PNG bytes.
pub fn encode_png(m: &Mat) -> Result<Vec<u8>> {
    let mut buf = Vector::<u8>::new();
    ensure!(
        imgcodecs::imencode(".png", m, &mut buf, &Vector::new())?,
        "PNG encoding failed"
    );
    Ok(buf.to_vec())
}

/// Write an OpenCV matrix as a PNG, atomically.
pub fn write_png_mat(path: &Path, m: &Mat) -> Result<()> {
    crate::util::write_atomic(path, &encode_png(m)?)
}

/// Write a grey image as a PNG, atomically.
pub fn write_png(path: &Path, img: &GrayImage) -> Result<()> {
    write_png_mat(path, &img.to_mat()?)
}

/// Gaussian blur of float intensities (sigma in pixels; 0 leaves them as they are).
pub fn blur_f32(width: u32, height: u32, v: &mut [f32], sigma: f64) -> Result<()> {
    if sigma <= 0.0 {
        return Ok(());
    }
    let src = Mat::new_rows_cols_with_data(height as i32, width as i32, v)?.try_clone()?;
    let mut dst = Mat::default();
    imgproc::gaussian_blur(
        &src,
        &mut dst,
        Size::new(0, 0),
        sigma,
        sigma,
        opencv::core::BORDER_REFLECT,
    )?;
    v.copy_from_slice(dst.data_typed::<f32>()?);
    Ok(())
}

/// Sample an image through a view map (bilinear; black where the map has no source).
pub fn remap(img: &GrayImage, map: &ViewMap) -> Result<GrayImage> {
    remap_with_fill(img, map, 0)
}

/// [`remap`] with grey level `fill` where the map has no source: a detector searching the
/// view then sees no edge where the fisheye's field ends.
pub fn remap_with_fill(img: &GrayImage, map: &ViewMap, fill: u8) -> Result<GrayImage> {
    let (w, h) = (map.width as i32, map.height as i32);
    let xs: Vec<f32> = map
        .src
        .iter()
        .map(|p| if p[0].is_nan() { -1e4 } else { p[0] })
        .collect();
    let ys: Vec<f32> = map
        .src
        .iter()
        .map(|p| if p[1].is_nan() { -1e4 } else { p[1] })
        .collect();
    let mx = Mat::new_rows_cols_with_data(h, w, &xs)?.try_clone()?;
    let my = Mat::new_rows_cols_with_data(h, w, &ys)?.try_clone()?;
    let mut dst = Mat::default();
    imgproc::remap(
        &img.to_mat()?,
        &mut dst,
        &mx,
        &my,
        imgproc::INTER_LINEAR,
        opencv::core::BORDER_CONSTANT,
        Scalar::all(fill as f64),
    )?;
    GrayImage::from_mat(&dst)
}

/// An overlay image: the LNES frame (`2 x h x w`: ON red, OFF blue) scaled to the sensor size
/// `(sw, sh)`, with 2D joints (sensor pixels) as green dots and the bones between them as
/// lines; written as a PNG, atomically.
pub fn write_pose_overlay(
    path: &Path,
    lnes: &[f32],
    (w, h): (u32, u32),
    (sw, sh): (u32, u32),
    joints: &[Option<[f64; 2]>],
    bones: &[(usize, usize)],
) -> Result<()> {
    use opencv::core::{CV_8UC3, Point, Scalar, Vec3b};
    let n = (w * h) as usize;
    anyhow::ensure!(
        lnes.len() >= 2 * n,
        "an LNES frame of {} values",
        lnes.len()
    );
    let mut small = Mat::new_rows_cols_with_default(h as i32, w as i32, CV_8UC3, Scalar::all(0.0))?;
    for y in 0..h as usize {
        for x in 0..w as usize {
            let (off, on) = (lnes[y * w as usize + x], lnes[n + y * w as usize + x]);
            let px = small.at_2d_mut::<Vec3b>(y as i32, x as i32)?;
            // BGR.
            *px = Vec3b::from([
                (off.clamp(0.0, 1.0) * 255.0) as u8,
                0,
                (on.clamp(0.0, 1.0) * 255.0) as u8,
            ]);
        }
    }
    let mut img = Mat::default();
    imgproc::resize(
        &small,
        &mut img,
        Size::new(sw as i32, sh as i32),
        0.0,
        0.0,
        imgproc::INTER_NEAREST,
    )?;
    let pt = |j: &[f64; 2]| Point::new(j[0].round() as i32, j[1].round() as i32);
    for (a, b) in bones {
        if let (Some(Some(pa)), Some(Some(pb))) = (joints.get(*a), joints.get(*b)) {
            imgproc::line(
                &mut img,
                pt(pa),
                pt(pb),
                Scalar::new(200.0, 200.0, 200.0, 0.0),
                2,
                imgproc::LINE_AA,
                0,
            )?;
        }
    }
    for j in joints.iter().flatten() {
        imgproc::circle(
            &mut img,
            pt(j),
            5,
            Scalar::new(40.0, 220.0, 40.0, 0.0),
            -1,
            imgproc::LINE_AA,
            0,
        )?;
    }
    write_png_mat(path, &img)
}
