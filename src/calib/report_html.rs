//! The HTML report of an intrinsic calibration: the figures of the camera file in a table and
//! three SVG plots (plotters) a browser shows without anything else: the per-image errors with
//! each image named, the residuals, and the corners over the image coloured by their error.
//!
//! Every figure the report states carries an `id` (`mean_px`, `rms_px`, `centre_u`, ...), so
//! that a test can read them back from the page a browser rendered and compare them with the
//! camera file.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Result, anyhow};
use plotters::coord::ranged1d::SegmentValue;
use plotters::prelude::*;

use super::intrinsics::{Intrinsics, View};

/// Blue for kept corners and views, red for rejected ones (the PNG report's colours).
const KEPT: RGBColor = RGBColor(30, 90, 200);
const REJECTED: RGBColor = RGBColor(220, 40, 40);

/// `s` safe inside HTML text and attributes.
fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A plotters error as an `anyhow` one (its error type borrows the backend).
fn plot_err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("drawing the report: {e}")
}

/// Per view, one row named by its image: the mean error as a bar, the RMS as a black tick.
/// Rows rather than columns, so that every name reads horizontally whatever its length.
fn per_image_svg(cal: &Intrinsics) -> Result<String> {
    let n = cal.views.len().max(1);
    let xmax = super::report::per_image_range_px(cal);
    let names: Vec<String> = cal.views.iter().map(|v| escape(&v.name)).collect();
    let longest = names.iter().map(|s| s.chars().count()).max().unwrap_or(4) as u32;
    let height = (110 + 18 * n as u32).min(20_000);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (860, height)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let mut chart = ChartBuilder::on(&root)
            .margin(12)
            .caption(
                "Per-image reprojection error (bar: mean, tick: RMS; red: rejected)",
                ("sans-serif", 16),
            )
            .x_label_area_size(45)
            .y_label_area_size((7 * longest + 20).clamp(60, 400))
            .build_cartesian_2d(0.0..xmax, (0..n).into_segmented())
            .map_err(plot_err)?;
        let label = |v: &SegmentValue<usize>| match v {
            SegmentValue::CenterOf(i) => names.get(*i).cloned().unwrap_or_default(),
            _ => String::new(),
        };
        chart
            .configure_mesh()
            .disable_y_mesh()
            .y_labels(n)
            .y_label_formatter(&label)
            .y_label_style(("sans-serif", 12))
            .x_desc("reprojection error (px)")
            .y_desc("image")
            .draw()
            .map_err(plot_err)?;
        chart
            .draw_series(cal.views.iter().enumerate().map(|(i, v)| {
                let c = if v.used { KEPT } else { REJECTED };
                let mut bar = Rectangle::new(
                    [
                        (0.0, SegmentValue::Exact(i)),
                        (v.mean_error_px, SegmentValue::Exact(i + 1)),
                    ],
                    c.filled(),
                );
                bar.set_margin(2, 2, 0, 0);
                bar
            }))
            .map_err(plot_err)?;
        chart
            .draw_series(cal.views.iter().enumerate().map(|(i, v)| {
                PathElement::new(
                    vec![
                        (v.rms_error_px, SegmentValue::Exact(i)),
                        (v.rms_error_px, SegmentValue::Exact(i + 1)),
                    ],
                    BLACK.stroke_width(2),
                )
            }))
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    Ok(svg)
}

/// Every corner's residual `(du, dv)`, clipped to the range shown.
fn residuals_svg(cal: &Intrinsics) -> Result<String> {
    let lim = super::report::residual_range_px(cal);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (460, 460)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let mut chart = ChartBuilder::on(&root)
            .margin(12)
            .caption("Residuals (red: rejected)", ("sans-serif", 16))
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(-lim..lim, -lim..lim)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("du (px)")
            .y_desc("dv (px)")
            .draw()
            .map_err(plot_err)?;
        chart
            .draw_series(cal.residuals.iter().map(|r| {
                let c = if r.4 { KEPT } else { REJECTED };
                Circle::new((r.2.clamp(-lim, lim), r.3.clamp(-lim, lim)), 2, c.filled())
            }))
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    Ok(svg)
}

/// Every corner where it lies in the image (rows down), coloured by its error from blue (0)
/// to red (1 px or more), and the centre of projection as a black ring.
fn coverage_svg(cal: &Intrinsics, views: &[View]) -> Result<String> {
    let (w, h) = (cal.camera.width as f64, cal.camera.height as f64);
    let scale = (560.0 / w).min(420.0 / h);
    let (pw, ph) = ((w * scale) as u32 + 90, (h * scale) as u32 + 80);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (pw, ph)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let mut chart = ChartBuilder::on(&root)
            .margin(12)
            .caption(
                "Corners over the image (colour: error, blue 0 to red 1 px)",
                ("sans-serif", 16),
            )
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..w, h..0.0)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("u (px)")
            .y_desc("v (px)")
            .draw()
            .map_err(plot_err)?;
        chart
            .draw_series(cal.residuals.iter().filter_map(|r| {
                let p = views.get(r.0)?.corners_px.get(r.1)?;
                let e = r.2.hypot(r.3).min(1.0);
                let c = RGBColor((255.0 * e) as u8, 60, (255.0 * (1.0 - e)) as u8);
                Some(Circle::new((p.x, p.y), 2, c.filled()))
            }))
            .map_err(plot_err)?;
        let c = cal.camera.centre;
        chart
            .draw_series(std::iter::once(Circle::new((c[0], c[1]), 6, BLACK)))
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    Ok(svg)
}

/// The page: the summary table, the bootstrap's uncertainty per ray angle, the three plots
/// and a table of the views.
pub fn html_report(cal: &Intrinsics, views: &[View]) -> Result<String> {
    let c = &cal.camera;
    let mut h = String::new();
    let row = |h: &mut String, label: &str, id: &str, value: String| {
        let _ = writeln!(h, "<tr><th>{label}</th><td id=\"{id}\">{value}</td></tr>");
    };
    h.push_str(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>hmdkit intrinsics report</title>\n<style>body{font-family:sans-serif;margin:2em}\
         table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:2px 8px;\
         text-align:right}th{text-align:left;font-weight:normal}</style></head><body>\n\
         <h1>hmdkit intrinsics report</h1>\n<table id=\"summary\">\n",
    );
    let used = cal.views.iter().filter(|v| v.used).count();
    row(&mut h, "views used", "views_used", format!("{used}"));
    row(&mut h, "views", "views", format!("{}", cal.views.len()));
    row(
        &mut h,
        "corners kept",
        "corners_used",
        format!("{}", cal.corners_used),
    );
    row(
        &mut h,
        "corners rejected",
        "corners_rejected",
        format!("{}", cal.corners_rejected),
    );
    row(
        &mut h,
        "mean reprojection error (px)",
        "mean_px",
        format!("{:.6}", cal.mean_error_px),
    );
    row(
        &mut h,
        "RMS reprojection error (px)",
        "rms_px",
        format!("{:.6}", cal.rms_error_px),
    );
    row(
        &mut h,
        "largest reprojection error (px)",
        "max_px",
        format!("{:.6}", cal.max_error_px),
    );
    row(
        &mut h,
        "centre u (px)",
        "centre_u",
        format!("{:.6}", c.centre[0]),
    );
    row(
        &mut h,
        "centre v (px)",
        "centre_v",
        format!("{:.6}", c.centre[1]),
    );
    row(&mut h, "image width (px)", "width", format!("{}", c.width));
    row(
        &mut h,
        "image height (px)",
        "height",
        format!("{}", c.height),
    );
    h.push_str("</table>\n");
    if let Some(b) = &cal.bootstrap {
        let _ = writeln!(
            h,
            "<p>Bootstrap over views ({} resamples): where a ray projects, 1 sigma (px)</p>\n\
             <table id=\"bootstrap\"><tr><th>off-axis (deg)</th>",
            b.resamples
        );
        for a in super::bootstrap::RAY_ANGLES_DEG {
            let _ = write!(h, "<td>{a:.0}</td>");
        }
        h.push_str("</tr><tr><th>1 sigma (px)</th>");
        for (i, s) in b.ray_px.iter().enumerate() {
            let _ = write!(h, "<td id=\"ray_sigma_{i}\">{s:.4}</td>");
        }
        h.push_str("</tr></table>\n");
    }
    for svg in [
        per_image_svg(cal)?,
        residuals_svg(cal)?,
        coverage_svg(cal, views)?,
    ] {
        h.push_str("<div class=\"plot\">\n");
        // An XML declaration has no place inside HTML.
        let body = match svg.strip_prefix("<?xml") {
            Some(rest) => rest.split_once("?>").map_or("", |(_, b)| b),
            None => svg.as_str(),
        };
        h.push_str(body.trim());
        h.push_str("\n</div>\n");
    }
    h.push_str(
        "<table id=\"views\"><tr><th>image</th><th>used</th><th>corners kept</th>\
         <th>mean (px)</th><th>RMS (px)</th><th>max (px)</th></tr>\n",
    );
    for v in &cal.views {
        let _ = writeln!(
            h,
            "<tr><th>{}</th><td>{}</td><td>{}</td><td>{:.4}</td><td>{:.4}</td><td>{:.4}</td></tr>",
            escape(&v.name),
            if v.used { "yes" } else { "no" },
            v.inlier_corners,
            v.mean_error_px,
            v.rms_error_px,
            v.max_error_px
        );
    }
    h.push_str("</table>\n</body></html>\n");
    Ok(h)
}

/// Write [`html_report`] to `path`, atomically.
pub fn write_html_report(path: &Path, cal: &Intrinsics, views: &[View]) -> Result<()> {
    crate::util::write_atomic(path, html_report(cal, views)?.as_bytes())
}
