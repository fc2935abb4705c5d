//! The headset trajectory written by `hmdkit track` and read by later stages: one row per
//! frame with `M_WC = T_head_from_world` and `M_WE = T_event_from_world` (row-major 4x4,
//! metres), as CSV or JSON (docs/formats.md).

use std::path::Path;

use anyhow::{Context, Result, bail, ensure};
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use super::track::TrackedFrame;
use crate::geometry::{iso_to_rows, rows_to_iso};

/// One frame of the trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryRow {
    /// Index in the capture's sorted frame list.
    pub frame: usize,
    /// Frame name (image stem or video frame number).
    pub name: String,
    /// `frame / fps`, seconds.
    pub time_s: f64,
    /// `solved`, `interpolated`, `too_few_views` or `failed: <why>`.
    pub status: String,
    /// Cameras used.
    pub views: Vec<String>,
    /// RMS reprojection error over the used views, pixels.
    pub residual_px: Option<f64>,
    /// `M_WC`: world -> head board.
    pub t_head_from_world: Option<Isometry3<f64>>,
    /// `M_WE = M_CE M_WC`: world -> event camera.
    pub t_event_from_world: Option<Isometry3<f64>>,
}

/// Rows of tracked frames: `names[frame]`, time at `fps`, `M_WE` through `t_event_from_head`.
pub fn rows_of(
    frames: &[TrackedFrame],
    names: &[String],
    fps: f64,
    t_event_from_head: &Isometry3<f64>,
) -> Vec<TrajectoryRow> {
    frames
        .iter()
        .map(|f| {
            let wc = f.t_world_from_board.map(|p| p.inverse());
            TrajectoryRow {
                frame: f.frame,
                name: names[f.frame].clone(),
                time_s: f.frame as f64 / fps,
                status: f.status.clone(),
                views: f.views.clone(),
                residual_px: f.residual_px.is_finite().then_some(f.residual_px),
                t_head_from_world: wc,
                t_event_from_world: wc.map(|wc| t_event_from_head * wc),
            }
        })
        .collect()
}

const MATRICES: [&str; 2] = ["M_WC", "M_WE"];

/// The CSV text: `frame,name,time_s,status,views,residual_px,M_WC_00..M_WC_33,M_WE_00..M_WE_33`;
/// views separated by spaces, empty cells where there is no pose.
pub fn format_csv(rows: &[TrajectoryRow]) -> String {
    let mut header: Vec<String> = ["frame", "name", "time_s", "status", "views", "residual_px"]
        .map(String::from)
        .to_vec();
    for p in MATRICES {
        for r in 0..4 {
            for c in 0..4 {
                header.push(format!("{p}_{r}{c}"));
            }
        }
    }
    let records = rows.iter().map(|f| {
        let mut cells = vec![
            f.frame.to_string(),
            f.name.clone(),
            format!("{:.6}", f.time_s),
            f.status.clone(),
            f.views.join(" "),
            f.residual_px.map(|r| r.to_string()).unwrap_or_default(),
        ];
        for m in [f.t_head_from_world, f.t_event_from_world] {
            let m = m.map(|m| iso_to_rows(&m));
            for r in 0..4 {
                for c in 0..4 {
                    cells.push(m.map(|m| m[r][c].to_string()).unwrap_or_default());
                }
            }
        }
        cells
    });
    // Names with a comma or a quote (a camera or file name) are quoted, not altered.
    crate::util::csv::format(std::iter::once(header).chain(records))
}

#[derive(Serialize, Deserialize)]
struct JsonRow {
    frame: usize,
    name: String,
    time_s: f64,
    status: String,
    views: Vec<String>,
    residual_px: Option<f64>,
    #[serde(rename = "M_WC")]
    m_wc: Option<[[f64; 4]; 4]>,
    #[serde(rename = "M_WE")]
    m_we: Option<[[f64; 4]; 4]>,
}

/// The JSON text: an array of objects with the CSV's fields, matrices as 4x4 arrays or null.
pub fn format_json(rows: &[TrajectoryRow]) -> Result<String> {
    let v: Vec<JsonRow> = rows
        .iter()
        .map(|f| JsonRow {
            frame: f.frame,
            name: f.name.clone(),
            time_s: f.time_s,
            status: f.status.clone(),
            views: f.views.clone(),
            residual_px: f.residual_px,
            m_wc: f.t_head_from_world.map(|m| iso_to_rows(&m)),
            m_we: f.t_event_from_world.map(|m| iso_to_rows(&m)),
        })
        .collect();
    Ok(serde_json::to_string_pretty(&v)?)
}

/// Write CSV, or JSON when the extension is `.json`, atomically.
pub fn write_trajectory(path: &Path, rows: &[TrajectoryRow]) -> Result<()> {
    let text = if is_json(path) {
        format_json(rows)?
    } else {
        format_csv(rows)
    };
    crate::util::write_atomic(path, text.as_bytes())
}

fn is_json(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"))
}

/// A checked rigid transform of a 4x4 row-major matrix.
pub(crate) fn rigid(m: &[[f64; 4]; 4], what: &dyn Fn() -> String) -> Result<Isometry3<f64>> {
    ensure!(
        m.iter().flatten().all(|x| x.is_finite()),
        "{}: non-finite number",
        what()
    );
    let iso = rows_to_iso(m);
    let back = iso_to_rows(&iso);
    let off = (0..4)
        .flat_map(|r| (0..4).map(move |c| (r, c)))
        .map(|(r, c)| (back[r][c] - m[r][c]).abs())
        .fold(0.0, f64::max);
    ensure!(
        off < 1e-6,
        "{}: not a rigid transform (rotation not orthonormal or last row not 0 0 0 1; off by {off:.2e})",
        what()
    );
    Ok(iso)
}

/// Read a trajectory written by [`write_trajectory`] (CSV, or JSON by extension).
pub fn read_trajectory(
    path: &Path,
) -> std::result::Result<Vec<TrajectoryRow>, crate::error::FileError> {
    read_trajectory_inner(path).map_err(|e| crate::error::FileError::malformed(path, e))
}

fn read_trajectory_inner(path: &Path) -> Result<Vec<TrajectoryRow>> {
    let text = crate::error::read_text(path)?;
    if is_json(path) {
        let v: Vec<JsonRow> =
            serde_json::from_str(&text).context("not a trajectory JSON (hmdkit track)")?;
        return v
            .into_iter()
            .map(|r| {
                let what = |m: &str| format!("frame {} {m}", r.frame);
                Ok(TrajectoryRow {
                    frame: r.frame,
                    time_s: r.time_s,
                    status: r.status,
                    views: r.views,
                    residual_px: r.residual_px,
                    t_head_from_world: r.m_wc.map(|m| rigid(&m, &|| what("M_WC"))).transpose()?,
                    t_event_from_world: r.m_we.map(|m| rigid(&m, &|| what("M_WE"))).transpose()?,
                    name: r.name,
                })
            })
            .collect();
    }
    let records = crate::util::csv::rows(path, &text)?;
    let mut records = records.iter();
    let header = records
        .next()
        .map(|r| r.cells.join(","))
        .unwrap_or_default();
    ensure!(
        header.starts_with("frame,name,time_s,status,views,residual_px,M_WC_00"),
        "not a trajectory CSV (hmdkit track): the header is {header:?}"
    );
    let mut rows = Vec::new();
    for record in records {
        let at = || format!("line {}", record.line);
        let cells: Vec<&str> = record.cells.iter().map(String::as_str).collect();
        if cells.len() != 6 + 32 {
            bail!("{}: {} cells, expected 38", at(), cells.len());
        }
        let num = |s: &str, what: &str| -> Result<f64> {
            s.parse::<f64>()
                .with_context(|| format!("{}: {what} {s:?} is not a number", at()))
        };
        let mat = |k: usize| -> Result<Option<Isometry3<f64>>> {
            let c = &cells[6 + 16 * k..6 + 16 * (k + 1)];
            if c.iter().all(|s| s.is_empty()) {
                return Ok(None);
            }
            let mut m = [[0.0; 4]; 4];
            for (j, s) in c.iter().enumerate() {
                m[j / 4][j % 4] = num(s, MATRICES[k])?;
            }
            Ok(Some(rigid(&m, &|| format!("{} {}", at(), MATRICES[k]))?))
        };
        rows.push(TrajectoryRow {
            frame: cells[0]
                .parse()
                .with_context(|| format!("{}: frame {:?} is not an index", at(), cells[0]))?,
            name: cells[1].to_string(),
            time_s: num(cells[2], "time_s")?,
            status: cells[3].to_string(),
            views: cells[4].split_whitespace().map(str::to_string).collect(),
            residual_px: if cells[5].is_empty() {
                None
            } else {
                Some(num(cells[5], "residual_px")?)
            },
            t_head_from_world: mat(0)?,
            t_event_from_world: mat(1)?,
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn rows() -> Vec<TrajectoryRow> {
        let a = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 1.3),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
        );
        let b = Isometry3::from_parts(
            Translation3::new(0.01, 0.02, 0.03),
            UnitQuaternion::from_euler_angles(-1.0, 0.5, 0.1),
        );
        vec![
            TrajectoryRow {
                frame: 0,
                name: "000000".into(),
                time_s: 0.0,
                status: "solved".into(),
                views: vec!["01".into(), "02".into()],
                residual_px: Some(0.25),
                t_head_from_world: Some(a),
                t_event_from_world: Some(b * a),
            },
            TrajectoryRow {
                frame: 1,
                name: "000001".into(),
                time_s: 1.0 / 30.0,
                status: "too_few_views".into(),
                views: vec!["01".into()],
                residual_px: None,
                t_head_from_world: None,
                t_event_from_world: None,
            },
        ]
    }

    fn close(a: &[TrajectoryRow], b: &[TrajectoryRow]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert_eq!(
                (x.frame, &x.name, &x.status, &x.views, x.residual_px),
                (y.frame, &y.name, &y.status, &y.views, y.residual_px)
            );
            assert!((x.time_s - y.time_s).abs() < 1e-6);
            for (p, q) in [
                (x.t_head_from_world, y.t_head_from_world),
                (x.t_event_from_world, y.t_event_from_world),
            ] {
                match (p, q) {
                    (None, None) => {}
                    (Some(p), Some(q)) => {
                        let d = p.inverse() * q;
                        assert!(d.translation.vector.norm() < 1e-12 && d.rotation.angle() < 1e-12);
                    }
                    _ => panic!("pose presence differs"),
                }
            }
        }
    }

    #[test]
    fn csv_and_json_read_back() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["t.csv", "t.json"] {
            let p = dir.path().join(name);
            write_trajectory(&p, &rows()).unwrap();
            close(&read_trajectory(&p).unwrap(), &rows());
        }
    }

    /// A frame name with a comma or quotes is quoted and reads back unchanged; a file saved
    /// by a spreadsheet (byte-order mark, CRLF) reads as the original.
    #[test]
    fn names_with_commas_and_spreadsheet_files_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.csv");
        let mut r = rows();
        r[0].name = "cam, \"left\" 0001".into();
        write_trajectory(&p, &r).unwrap();
        let back = read_trajectory(&p).unwrap();
        assert_eq!(back[0].name, r[0].name);
        close(&back, &r);
        let text = std::fs::read_to_string(&p).unwrap();
        std::fs::write(&p, format!("\u{feff}{}", text.replace('\n', "\r\n"))).unwrap();
        close(&read_trajectory(&p).unwrap(), &r);
    }

    #[test]
    fn half_turns_read_back() {
        let a = Isometry3::from_parts(
            Translation3::new(0.0, 0.7, 1.5),
            UnitQuaternion::from_axis_angle(&nalgebra::Vector3::x_axis(), 3.0),
        ) * Isometry3::rotation(nalgebra::Vector3::new(0.0, 0.0, std::f64::consts::PI));
        let back = rigid(&iso_to_rows(&a), &|| "m".into()).unwrap();
        let d = a.inverse() * back;
        assert!(d.rotation.angle() < 1e-12 && d.translation.vector.norm() < 1e-12);
    }

    #[test]
    fn non_rigid_and_non_finite_matrices_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.csv");
        let text = format_csv(&rows());
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        let mut cells: Vec<String> = lines[1].split(',').map(str::to_string).collect();
        cells[6] = "2.0".into();
        lines[1] = cells.join(",");
        std::fs::write(&p, lines.join("\n")).unwrap();
        let e = format!("{:#}", read_trajectory(&p).unwrap_err());
        assert!(
            e.contains("line 2 M_WC") && e.contains("not a rigid"),
            "{e}"
        );
        cells[6] = "NaN".into();
        lines[1] = cells.join(",");
        std::fs::write(&p, lines.join("\n")).unwrap();
        let e = format!("{:#}", read_trajectory(&p).unwrap_err());
        assert!(e.contains("non-finite"), "{e}");
    }
}
