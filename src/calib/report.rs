//! The PNG report of an intrinsic calibration: per-image error bars, residual scatter, and
//! corner coverage over the image. Drawn with OpenCV (no font files needed). The HTML report
//! beside it ([`super::report_html`]) names each image under its bar and holds the figures.

use std::path::Path;

use anyhow::Result;
use opencv::core::{CV_8UC3, Mat, Point, Rect, Scalar};
use opencv::imgproc;

use super::intrinsics::{Intrinsics, View};

const W: i32 = 1500;
const H: i32 = 560;

fn text(m: &mut Mat, s: &str, x: i32, y: i32, scale: f64) -> Result<()> {
    imgproc::put_text(
        m,
        s,
        Point::new(x, y),
        imgproc::FONT_HERSHEY_SIMPLEX,
        scale,
        Scalar::all(20.0),
        1,
        imgproc::LINE_AA,
        false,
    )?;
    Ok(())
}

fn line(m: &mut Mat, a: (i32, i32), b: (i32, i32), c: Scalar, t: i32) -> Result<()> {
    imgproc::line(
        m,
        Point::new(a.0, a.1),
        Point::new(b.0, b.1),
        c,
        t,
        imgproc::LINE_AA,
        0,
    )?;
    Ok(())
}

/// The per-image chart's range: the largest mean or RMS error of a view, 15 % over, at least
/// 0.0575 px. Both reports use it.
pub(super) fn per_image_range_px(cal: &Intrinsics) -> f64 {
    cal.views
        .iter()
        .map(|v| v.rms_error_px.max(v.mean_error_px))
        .fold(0.05, f64::max)
        * 1.15
}

/// The residual scatter's half range: the largest residual component, 0.1 to 3 px. Both
/// reports use it.
pub(super) fn residual_range_px(cal: &Intrinsics) -> f64 {
    cal.residuals
        .iter()
        .map(|r| r.2.abs().max(r.3.abs()))
        .fold(0.1, f64::max)
        .min(3.0)
}

/// Write the report PNG (atomically), and the HTML report beside it (`path` with the extension
/// `html`, [`super::report_html`]).
pub fn write_report(path: &Path, cal: &Intrinsics, views: &[View]) -> Result<()> {
    write_png_report(path, cal, views)?;
    super::report_html::write_html_report(&path.with_extension("html"), cal, views)
}

/// The report PNG alone.
fn write_png_report(path: &Path, cal: &Intrinsics, views: &[View]) -> Result<()> {
    let mut m = Mat::new_rows_cols_with_default(H, W, CV_8UC3, Scalar::all(255.0))?;
    let blue = Scalar::new(200.0, 90.0, 30.0, 0.0);
    let red = Scalar::new(40.0, 40.0, 220.0, 0.0);
    let grey = Scalar::all(160.0);
    text(
        &mut m,
        &format!(
            "mean reprojection error {:.3} px, RMS {:.3} px, max {:.3} px ({} corners, {} rejected)",
            cal.mean_error_px,
            cal.rms_error_px,
            cal.max_error_px,
            cal.corners_used,
            cal.corners_rejected
        ),
        20,
        28,
        0.6,
    )?;

    // Panel 1: per-image mean (bar) and RMS (tick).
    let (x0, y0, pw, ph) = (60, 70, 420, 420);
    text(
        &mut m,
        "per-image error (bar: mean, tick: RMS), px",
        x0 - 40,
        y0 - 10,
        0.45,
    )?;
    let ymax = per_image_range_px(cal);
    line(&mut m, (x0, y0 + ph), (x0 + pw, y0 + ph), grey, 1)?;
    line(&mut m, (x0, y0), (x0, y0 + ph), grey, 1)?;
    text(&mut m, &format!("{ymax:.2}"), x0 - 50, y0 + 5, 0.4)?;
    text(&mut m, "0", x0 - 15, y0 + ph, 0.4)?;
    text(&mut m, "px", x0 - 35, y0 + ph / 2, 0.4)?;
    text(
        &mut m,
        &format!(
            "image 1..{} in input order (named in the HTML report)",
            cal.views.len()
        ),
        x0,
        y0 + ph + 22,
        0.4,
    )?;
    let n = cal.views.len().max(1) as i32;
    let bw = (pw / n).max(2);
    for (i, v) in cal.views.iter().enumerate() {
        let x = x0 + i as i32 * bw;
        let hb = (v.mean_error_px / ymax * ph as f64) as i32;
        let c = if v.used { blue } else { red };
        imgproc::rectangle(
            &mut m,
            Rect::new(x + 1, y0 + ph - hb, (bw - 2).max(1), hb.max(1)),
            c,
            -1,
            imgproc::LINE_8,
            0,
        )?;
        let yr = y0 + ph - (v.rms_error_px / ymax * ph as f64) as i32;
        line(&mut m, (x, yr), (x + bw - 1, yr), Scalar::all(0.0), 2)?;
    }

    // Panel 2: residual scatter.
    let (cx, cy, half) = (760, 70 + 210, 200);
    let lim = residual_range_px(cal);
    text(
        &mut m,
        &format!("residuals (du, dv), +-{lim:.2} px; red: rejected"),
        cx - half,
        60,
        0.45,
    )?;
    imgproc::rectangle(
        &mut m,
        Rect::new(cx - half, cy - half, 2 * half, 2 * half),
        grey,
        1,
        imgproc::LINE_8,
        0,
    )?;
    line(&mut m, (cx - half, cy), (cx + half, cy), grey, 1)?;
    line(&mut m, (cx, cy - half), (cx, cy + half), grey, 1)?;
    for r in &cal.residuals {
        let x = cx + (r.2.clamp(-lim, lim) / lim * half as f64) as i32;
        let y = cy + (r.3.clamp(-lim, lim) / lim * half as f64) as i32;
        imgproc::circle(
            &mut m,
            Point::new(x, y),
            2,
            if r.4 { blue } else { red },
            -1,
            imgproc::LINE_AA,
            0,
        )?;
    }

    // Panel 3: corner coverage over the image.
    let (iw, ih) = (cal.camera.width as f64, cal.camera.height as f64);
    let s = (440.0 / iw).min(420.0 / ih);
    let (ox, oy) = (1020, 70);
    text(
        &mut m,
        "corner coverage (colour: error, blue 0 -> red 1 px)",
        ox,
        60,
        0.45,
    )?;
    imgproc::rectangle(
        &mut m,
        Rect::new(ox, oy, (iw * s) as i32, (ih * s) as i32),
        grey,
        1,
        imgproc::LINE_8,
        0,
    )?;
    let c = cal.camera.centre;
    imgproc::circle(
        &mut m,
        Point::new(ox + (c[0] * s) as i32, oy + (c[1] * s) as i32),
        5,
        Scalar::all(0.0),
        1,
        imgproc::LINE_AA,
        0,
    )?;
    for r in &cal.residuals {
        let p = views[r.0].corners_px[r.1];
        let e = (r.2.hypot(r.3)).min(1.0);
        let col = Scalar::new(255.0 * (1.0 - e), 60.0, 255.0 * e, 0.0);
        imgproc::circle(
            &mut m,
            Point::new(ox + (p.x * s) as i32, oy + (p.y * s) as i32),
            2,
            col,
            -1,
            imgproc::LINE_AA,
            0,
        )?;
    }
    crate::imageio::write_png_mat(path, &m)
}
