//! Where `hmdkit run` writes poses: JSON lines (a file or stdout) or CSV, and optionally MCAP
//! for Foxglove. Files appear whole when finished, or not at all.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result, bail};

use super::StepOutput;
use super::runner::Window;
use crate::camera::{Camera, CameraModel};
use crate::export::mcap::PoseMcap;
use crate::util::AtomicFile;

enum Lines {
    Stdout(std::io::Stdout),
    Jsonl(AtomicFile),
    Csv(AtomicFile),
}

/// Pose output: one JSON line `{"t_us", "events", "j3d" (16 x 3, m)[, "j2d"]}` or one CSV row
/// per window.
pub struct PoseWriter {
    lines: Lines,
    name: String,
    mcap: Option<PoseMcap>,
    camera: Option<Camera>,
    /// Folder of overlay PNGs (`<window>.png`), with the sensor size.
    overlay: Option<(std::path::PathBuf, (u32, u32))>,
    /// The live view (`run --live`), with the sensor size.
    live: Option<(crate::export::live::LiveView, (u32, u32))>,
    windows: u64,
}

impl PoseWriter {
    /// `out`: `.jsonl`, `.csv`, or `-` (JSON lines on stdout). With `camera`, JSON lines carry
    /// the 2D joints (pixels, `null` where a joint does not project).
    pub fn create(out: &Path, mcap: Option<&Path>, camera: Option<Camera>) -> Result<Self> {
        let ext = out.extension().and_then(|e| e.to_str()).unwrap_or("");
        let lines = if out.as_os_str() == "-" {
            Lines::Stdout(std::io::stdout())
        } else if ext == "jsonl" {
            Lines::Jsonl(AtomicFile::create(out)?)
        } else if ext == "csv" {
            let mut f = AtomicFile::create(out)?;
            let mut head = vec!["t_us".to_string(), "events".to_string()];
            for j in crate::body::skeleton::JOINTS {
                for c in ["x", "y", "z"] {
                    head.push(format!("{j}_{c}"));
                }
            }
            writeln!(f, "{}", head.join(","))?;
            Lines::Csv(f)
        } else {
            bail!(
                "{}: poses go to .jsonl or .csv (or - for stdout)",
                out.display()
            );
        };
        Ok(Self {
            lines,
            name: out.display().to_string(),
            mcap: mcap.map(PoseMcap::create).transpose()?,
            camera,
            overlay: None,
            live: None,
            windows: 0,
        })
    }

    /// Also render each pose over its LNES frame into `dir/<window>.png` (needs a camera for
    /// the 2D joints; `sensor` is the image size).
    pub fn with_overlay(mut self, dir: &Path, sensor: (u32, u32)) -> Result<Self> {
        anyhow::ensure!(
            self.camera.is_some(),
            "an overlay needs the camera calibration (--calib) to place the joints"
        );
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create folder", dir.display()))?;
        self.overlay = Some((dir.to_path_buf(), sensor));
        Ok(self)
    }

    /// Also send every pose to a live view served on `addr` (`host:port`,
    /// [`crate::export::live`]); `sensor` is the image size of the 2D joints. Returns the URL
    /// clients connect to.
    pub fn with_live(mut self, addr: &str, sensor: (u32, u32)) -> Result<(Self, String)> {
        let view = crate::export::live::LiveView::start(addr)?;
        let url = view.url();
        self.live = Some((view, sensor));
        Ok((self, url))
    }

    /// Write one window's pose.
    pub fn write(&mut self, w: &Window, o: &StepOutput) -> Result<()> {
        let j3d: Vec<[f64; 3]> = o
            .j3d
            .chunks(3)
            .map(|c| [c[0] as f64, c[1] as f64, c[2] as f64])
            .collect();
        // The LNES frame's size, from the model contract (2 x H x W).
        let (fw, fh) = (
            super::contract::LNES_SHAPE[3] as u32,
            super::contract::LNES_SHAPE[2] as u32,
        );
        // 2D joints (sensor pixels), projected once for the JSON line and the overlay.
        let j2d: Option<Vec<Option<[f64; 2]>>> = self.camera.as_ref().map(|cam| {
            j3d.iter()
                .map(|j| {
                    cam.project(&nalgebra::Vector3::from(*j))
                        .map(|p| [p.x, p.y])
                })
                .collect()
        });
        let json_line = || -> Result<String> {
            let mut line = serde_json::json!({"t_us": w.t_end_us, "events": w.events, "j3d": j3d});
            if let Some(j2d) = &j2d {
                line["j2d"] = serde_json::json!(j2d);
            }
            Ok(serde_json::to_string(&line)?)
        };
        let res = match &mut self.lines {
            Lines::Stdout(s) => writeln!(s.lock(), "{}", json_line()?),
            Lines::Jsonl(f) => writeln!(f, "{}", json_line()?),
            Lines::Csv(f) => {
                let mut row = vec![w.t_end_us.to_string(), w.events.to_string()];
                row.extend(j3d.iter().flatten().map(|v| v.to_string()));
                writeln!(f, "{}", row.join(","))
            }
        };
        res.with_context(|| format!("{}: write failed", self.name))?;
        if let (Some((dir, sensor)), Some(j2d)) = (&self.overlay, &j2d) {
            let bones: Vec<(usize, usize)> = crate::body::skeleton::BONE_PARENTS
                .iter()
                .enumerate()
                .filter_map(|(j, p)| p.map(|p| (j, p)))
                .collect();
            crate::imageio::write_pose_overlay(
                &dir.join(format!("{:06}.png", self.windows)),
                &w.lnes,
                (fw, fh),
                *sensor,
                j2d,
                &bones,
            )?;
        }
        self.windows += 1;
        if let Some((live, sensor)) = &mut self.live {
            live.pose(crate::export::live::LivePose {
                t_us: w.t_end_us,
                events: w.events,
                j3d: &j3d,
                j2d: j2d.as_deref().map(|j| (j, *sensor)),
                lnes: (&w.lnes, (fw, fh)),
                latency_ms: w.ready.elapsed().as_secs_f64() * 1e3,
                dropped_windows: w.dropped_before,
            });
        }
        if let Some(m) = &mut self.mcap {
            m.write((w.t_end_us.max(0) as u64) * 1000, &j3d, &w.lnes, fw, fh)?;
        }
        Ok(())
    }

    /// Flush and rename the files into place.
    pub fn finish(self) -> Result<()> {
        match self.lines {
            Lines::Stdout(s) => s.lock().flush()?,
            Lines::Jsonl(f) | Lines::Csv(f) => f.finish()?,
        }
        if let Some(m) = self.mcap {
            m.finish()?;
        }
        Ok(())
    }
}
