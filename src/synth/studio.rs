//! A synthetic capture studio for the hand-eye chain: a floor board, a head board on the
//! helmet, the headset's event camera above the floor board, and an external RGB camera at
//! several places seeing both boards.

use std::path::Path;

use anyhow::Result;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;

use super::RenderOptions;
use super::board::{RayCache, finish_image, render_scene};
use crate::camera::formats::{CameraFormat, CameraMeta, format_camera};
use crate::camera::{Camera, Pinhole};
use crate::geometry::iso_to_rows;
use crate::imageio::{GrayImage, write_png};
use crate::target::Target;
use rayon::prelude::*;

/// The studio's geometry. World = the floor board's frame (z into the floor), metres.
#[derive(Debug, Clone)]
pub struct Studio {
    /// The floor board's target.
    pub floor: Target,
    /// The head board's target.
    pub head: Target,
    /// The event camera's pose in the world.
    pub t_world_from_event: Isometry3<f64>,
    /// The truth the hand-eye calibration must recover (`M_CE`).
    pub t_event_from_head: Isometry3<f64>,
    /// The RGB camera's model.
    pub rgb: Pinhole,
    /// The RGB camera's pose in the world at each of its images.
    pub t_world_from_rgb: Vec<Isometry3<f64>>,
}

/// Camera pose at `eye` looking at `target`, image rows along `down_hint`.
pub fn look_at(eye: Vector3<f64>, target: Vector3<f64>, down_hint: Vector3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let x = down_hint.cross(&z).normalize();
    let y = z.cross(&x);
    let rot = UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_basis_unchecked(&[
        x, y, z,
    ]));
    Isometry3::from_parts(Translation3::from(eye), rot)
}

impl Studio {
    /// The reference studio of the tests and the demo. Both boards have one odd and one even
    /// number of squares, so their colours fix the corner labelling in every view.
    pub fn reference() -> Self {
        let floor = Target::checkerboard("floor-6x9-100mm", 6, 9, 0.1);
        let head = Target::checkerboard("head-5x6-50mm", 5, 6, 0.05);
        // The headset 0.7 m above the floor board, tilted, looking down at it.
        let t_world_from_event = Isometry3::from_parts(
            Translation3::new(0.35, 0.25, -0.7),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 0.4),
        );
        // The head board 11 cm behind the lens, printed side up (its z along the camera's z).
        let t_event_from_head = Isometry3::from_parts(
            Translation3::new(-0.12, -0.09, -0.11),
            UnitQuaternion::from_euler_angles(0.05, -0.04, 0.1),
        );
        let rgb = Pinhole::new(
            1920,
            1080,
            [1400.0, 1400.0],
            [959.5, 539.5],
            [-0.08, 0.03, 0.0, 0.0, 0.0],
        )
        .expect("valid camera");
        // RGB camera places around the scene, 1.5 to 2.2 m from it, at different heights.
        let mid = Vector3::new(0.4, 0.3, -0.35);
        let t_world_from_rgb = [
            (2.0, 0.3, -1.6),
            (0.4, 2.0, -1.8),
            (1.7, 1.6, -1.2),
            (-0.9, 1.4, -1.7),
            (2.0, -0.8, -1.9),
            (1.2, 1.9, -2.1),
        ]
        .iter()
        .map(|&(x, y, z)| look_at(Vector3::new(x, y, z), mid, Vector3::new(0.0, 0.0, 1.0)))
        .collect();
        Self {
            floor,
            head,
            t_world_from_event,
            t_event_from_head,
            rgb,
            t_world_from_rgb,
        }
    }

    /// Render the capture into `dir`: `ev/evN.png` (event camera), `rgb/rgbN.png`,
    /// `event.yaml`, `rgb.yaml`, `floor.yaml`, `head.yaml` and `truth.yaml` (`T_event_from_head`).
    pub fn write(
        &self,
        event_camera: &Camera,
        event_frames: usize,
        dir: &Path,
        seed: u64,
    ) -> Result<()> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let opts = RenderOptions::default();
        let (w, h) = crate::camera::CameraModel::image_size(event_camera);
        let rays = RayCache::new(event_camera, 3);
        let t_event_from_floor = self.t_world_from_event.inverse();
        for k in 0..event_frames {
            let refl = render_scene(
                &rays,
                &[
                    (&self.floor, &t_event_from_floor),
                    (&self.head, &self.t_event_from_head),
                ],
                &opts,
            );
            write_png(
                &dir.join(format!("ev/ev{k}.png")),
                &finish_image(w, h, refl, &opts, &mut rng)?,
            )?;
        }
        let rgb_cam = Camera::Pinhole(self.rgb.clone());
        let rgb_rays = RayCache::new(&rgb_cam, 2);
        let t_world_from_head = self.t_world_from_event * self.t_event_from_head;
        for (k, wr) in self.t_world_from_rgb.iter().enumerate() {
            let (tf, th) = (wr.inverse(), wr.inverse() * t_world_from_head);
            let refl = render_scene(&rgb_rays, &[(&self.floor, &tf), (&self.head, &th)], &opts);
            write_png(
                &dir.join(format!("rgb/rgb{k}.png")),
                &finish_image(self.rgb.width, self.rgb.height, refl, &opts, &mut rng)?,
            )?;
        }
        let meta = CameraMeta::default();
        crate::util::write_atomic(
            &dir.join("event.yaml"),
            format_camera(event_camera, &meta, CameraFormat::Hmdkit)?.as_bytes(),
        )?;
        crate::util::write_atomic(
            &dir.join("rgb.yaml"),
            format_camera(&rgb_cam, &meta, CameraFormat::Hmdkit)?.as_bytes(),
        )?;
        crate::util::write_atomic(
            &dir.join("floor.yaml"),
            serde_yaml_ng::to_string(&self.floor)?.as_bytes(),
        )?;
        crate::util::write_atomic(
            &dir.join("head.yaml"),
            serde_yaml_ng::to_string(&self.head)?.as_bytes(),
        )?;
        let truth =
            serde_json::json!({ "T_event_from_head": iso_to_rows(&self.t_event_from_head) });
        crate::util::write_atomic(
            &dir.join("truth.yaml"),
            serde_yaml_ng::to_string(&truth)?.as_bytes(),
        )?;
        Ok(())
    }
}

impl Studio {
    /// The raw event recording (AEDAT 4 or events.h5, by extension) of the floor board slid
    /// diagonally into its place (`T_event_from_floor`) and held there, as the paper's hand-eye
    /// procedure records it, simulated as [`super::raw::simulate_session`] does. Returns the
    /// slide's truth.
    pub fn write_event_recording(
        &self,
        event_camera: &Camera,
        raw: &super::raw::RawOptions,
        path: &Path,
        seed: u64,
    ) -> Result<super::raw::SlideTruth> {
        let (events, mut slides) = super::raw::simulate_session_seeded(
            event_camera,
            &self.floor,
            &[self.t_world_from_event.inverse()],
            raw,
            &RenderOptions::default(),
            seed,
        )?;
        let sensor = crate::camera::CameraModel::image_size(event_camera);
        crate::events::convert::convert_source(
            Box::new(crate::events::MemorySource::new(events, Some(sensor))),
            path,
            sensor,
            None,
        )?;
        Ok(slides.remove(0))
    }

    /// The RGB camera places as a calibrated rig (cameras `01`, `02`, …).
    pub fn rig(&self, cameras: usize) -> Vec<crate::camera::easymocap::RigCamera> {
        self.t_world_from_rgb
            .iter()
            .take(cameras)
            .enumerate()
            .map(|(i, w)| crate::camera::easymocap::RigCamera {
                name: format!("{:02}", i + 1),
                camera: self.rgb.clone(),
                t_camera_from_world: w.inverse(),
            })
            .collect()
    }

    /// `T_world_from_head` at frame `k` of a smooth synthetic trajectory: the wearer turns and
    /// walks a little (about 8 mm, 1.1 deg yaw per frame).
    pub fn head_trajectory(&self, k: usize) -> Isometry3<f64> {
        let t = k as f64 * 0.1;
        let moved = Isometry3::from_parts(
            nalgebra::Translation3::new(0.1 * t.sin(), 0.08 * t, -0.05 * t.cos()),
            nalgebra::UnitQuaternion::from_euler_angles(0.1 * t.sin(), 0.05 * t, 0.2 * t),
        );
        moved * self.t_world_from_event * self.t_event_from_head
    }

    /// A recording of the rig in EasyMocap layout: `intri.yml`, `extri.yml` and
    /// `images/<camera>/<frame:06>.png` (or `videos/<camera>.avi`, Motion-JPEG at 30 fps, with
    /// `video`) of the head board at `t_world_from_head[k]` (alone: a second board with at least
    /// as many corners would hold the head board's pattern). Returns the rig.
    pub fn write_capture(
        &self,
        cameras: usize,
        t_world_from_head: &[Isometry3<f64>],
        dir: &Path,
        seed: u64,
        video: bool,
    ) -> Result<Vec<crate::camera::easymocap::RigCamera>> {
        let rig = self.rig(cameras);
        crate::camera::easymocap::write_rig(&dir.join("intri.yml"), &dir.join("extri.yml"), &rig)?;
        let opts = RenderOptions::default();
        let rays = RayCache::new(&Camera::Pinhole(self.rgb.clone()), 2);
        for (ci, cam) in rig.iter().enumerate() {
            // Frames render in parallel, each with its own noise stream (deterministic).
            let frames: Vec<GrayImage> = t_world_from_head
                .par_iter()
                .enumerate()
                .map(|(k, th)| {
                    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
                        seed ^ ((ci as u64) << 32 | k as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15),
                    );
                    let tb = cam.t_camera_from_world * th;
                    let refl = render_scene(&rays, &[(&self.head, &tb)], &opts);
                    finish_image(self.rgb.width, self.rgb.height, refl, &opts, &mut rng)
                })
                .collect::<Result<_>>()?;
            if video {
                crate::imageio::write_mjpeg_avi(
                    &dir.join(format!("videos/{}.avi", cam.name)),
                    &frames,
                    30.0,
                )?;
            } else {
                for (k, img) in frames.iter().enumerate() {
                    write_png(&dir.join(format!("images/{}/{k:06}.png", cam.name)), img)?;
                }
            }
        }
        Ok(rig)
    }
}

/// What [`Studio::write_all`] renders.
#[derive(Debug, Clone)]
pub struct StudioOptions {
    /// Event-camera frames of the floor board (hand-eye input).
    pub event_frames: usize,
    /// RGB cameras of the tracking rig (at most 6).
    pub cameras: usize,
    /// Frames of the tracked recording.
    pub frames: usize,
    /// Write the recording as videos instead of images.
    pub video: bool,
    /// Also write `handeye/slide.aedat4`, the raw events of the floor board slid into place
    /// (see [`Studio::write_event_recording`]).
    pub event_recording: bool,
    /// Seed of the random poses and noise.
    pub seed: u64,
}

impl Studio {
    /// Everything the extrinsics need, with the truth: `handeye/` (see [`Studio::write`]) and
    /// `capture/` (see [`Studio::write_capture`]) with `capture/truth.csv`, the true trajectory
    /// in `hmdkit track`'s format (status `truth`). Returns the truth rows.
    pub fn write_all(
        &self,
        event_camera: &Camera,
        dir: &Path,
        opts: &StudioOptions,
    ) -> Result<Vec<crate::extrinsics::trajectory::TrajectoryRow>> {
        anyhow::ensure!(
            (1..=self.t_world_from_rgb.len()).contains(&opts.cameras),
            "the studio has 1 to {} RGB cameras, {} asked",
            self.t_world_from_rgb.len(),
            opts.cameras
        );
        anyhow::ensure!(
            opts.event_frames >= 1 && opts.frames >= 1,
            "at least one event frame and one recording frame are needed"
        );
        self.write(
            event_camera,
            opts.event_frames,
            &dir.join("handeye"),
            opts.seed,
        )?;
        if opts.event_recording {
            self.write_event_recording(
                event_camera,
                &super::raw::RawOptions::default(),
                &dir.join("handeye/slide.aedat4"),
                opts.seed,
            )?;
        }
        let truth: Vec<Isometry3<f64>> =
            (0..opts.frames).map(|k| self.head_trajectory(k)).collect();
        let rig = self.write_capture(
            opts.cameras,
            &truth,
            &dir.join("capture"),
            opts.seed.wrapping_add(1),
            opts.video,
        )?;
        let names: Vec<String> = rig.iter().map(|r| r.name.clone()).collect();
        let rows: Vec<crate::extrinsics::trajectory::TrajectoryRow> = truth
            .iter()
            .enumerate()
            .map(|(k, t_world_from_head)| {
                let wc = t_world_from_head.inverse();
                crate::extrinsics::trajectory::TrajectoryRow {
                    frame: k,
                    name: format!("{k:06}"),
                    time_s: k as f64 / 30.0,
                    status: "truth".into(),
                    views: names.clone(),
                    residual_px: None,
                    t_head_from_world: Some(wc),
                    t_event_from_world: Some(self.t_event_from_head * wc),
                }
            })
            .collect();
        crate::extrinsics::trajectory::write_trajectory(&dir.join("capture/truth.csv"), &rows)?;
        Ok(rows)
    }
}
