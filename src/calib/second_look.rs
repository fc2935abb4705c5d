//! The second look: images and moments where no board was found, searched again on pinhole
//! views through a first calibration ([`crate::target::through_model`]), before the final one.
//!
//! A board found this way is refined as a board found directly would be (on the events, or
//! with the trail fit), and kept only where the first model explains its corners (a board pose
//! through it within [`accept_rms_px`]), so that a grid the view made up does not enter the
//! calibration.

use std::path::PathBuf;

use anyhow::Result;
use rayon::prelude::*;

use super::event_frames::Frame;
use super::intrinsics::{Intrinsics, View};
use super::pipeline::{Detections, with_trail};
use crate::camera::Camera;
use crate::imageio::read_gray;
use crate::target::Target;
use crate::target::detect::Detection;
use crate::target::through_model::detect_through_model;

/// An input where no board was found on the first look.
#[derive(Debug, Clone)]
pub enum Missed {
    /// An image of a folder; `trails`: fit its corners with the trail, as the first look's
    /// boards are.
    Image {
        /// Its index in [`Detections::status`].
        index: usize,
        /// The file.
        path: PathBuf,
        /// Fit the corners with the image's trail.
        trails: bool,
    },
    /// The image of a recording's moment; `refine_on_events`: refit the corners on the events
    /// ([`super::event_corners::refine_corners`]).
    Moment {
        /// Its index in [`Detections::status`].
        index: usize,
        /// The moment's image.
        frame: Box<Frame>,
        /// Refit the corners on the events.
        refine_on_events: bool,
    },
}

impl Missed {
    fn index(&self) -> usize {
        match self {
            Missed::Image { index, .. } | Missed::Moment { index, .. } => *index,
        }
    }
}

/// The largest RMS (pixels) of a board pose through the first model that a second-look board
/// may have: 1.25 times the worst view the first calibration kept. Boards the first look
/// missed are often poorly imaged (a flow fit that left their corners soft), and their
/// corners then sit 0.8-1.8 px RMS off a board through the true camera as much as through the
/// first model (simulated sessions): such a view would add its error, not the rim's
/// constraint, and the first model is not what refuses it.
pub fn accept_rms_px(first: &Intrinsics) -> f64 {
    1.25 * first
        .views
        .iter()
        .filter(|v| v.used)
        .map(|v| v.rms_error_px)
        .fold(0.0, f64::max)
}

/// Look again at every `missed` input through `first`'s model; each board found and accepted
/// becomes a view (in input order among the others) and its status `found` with
/// `second_look` set. Returns how many were added.
pub fn second_look(
    det: &mut Detections,
    missed: &[Missed],
    target: &Target,
    first: &Intrinsics,
    parts: bool,
) -> Result<usize> {
    let cam = Camera::Scaramuzza(first.camera.clone());
    let limit = accept_rms_px(first);
    let found: Vec<Option<(usize, Detection)>> = missed
        .par_iter()
        .map(|m| -> Result<Option<(usize, Detection)>> {
            let d = match m {
                Missed::Image { path, trails, .. } => {
                    let img = read_gray(path)?;
                    let Some(d) = detect_through_model(&img, target, &cam, parts)? else {
                        return Ok(None);
                    };
                    if *trails {
                        with_trail(&img, d, path, None).0
                    } else {
                        d
                    }
                }
                Missed::Moment {
                    frame,
                    refine_on_events,
                    ..
                } => {
                    let Some(mut d) = detect_through_model(&frame.image, target, &cam, parts)?
                    else {
                        return Ok(None);
                    };
                    if *refine_on_events {
                        d.corners = super::event_corners::refine_corners(
                            frame, &d.corners, d.grid.0, d.grid.1,
                        )
                        .0;
                    }
                    d
                }
            };
            let board = target.corners_of_grid(d.grid.0, d.grid.1);
            let rms = crate::geometry::pnp::board_pose_rms_px(&cam, &board, &d.corners)
                .ok()
                .map(|(_, r)| r);
            let name = &det.status[m.index()].image;
            match rms {
                Some(r) if r <= limit => {
                    log::info!("{name}: board found on the second look (RMS {r:.2} px through the first model)");
                    Ok(Some((m.index(), d)))
                }
                r => {
                    log::debug!(
                        "{name}: second-look board refused: RMS {} px through the first model (limit {limit:.2})",
                        r.map_or("-".to_string(), |r| format!("{r:.2}"))
                    );
                    Ok(None)
                }
            }
        })
        .collect::<Result<_>>()?;
    let mut added = 0;
    for (index, d) in found.into_iter().flatten() {
        let st = &mut det.status[index];
        st.status = "found".to_string();
        st.detector = Some(d.detector);
        st.grid = Some([d.grid.0, d.grid.1]);
        st.second_look = true;
        let part = d
            .is_part()
            .then(|| target.corners_of_grid(d.grid.0, d.grid.1));
        det.views.push(View {
            name: st.image.clone(),
            corners_px: d.corners,
            board_m: part,
        });
        added += 1;
    }
    // Views in input order, as the first look lists them.
    let order: std::collections::HashMap<&str, usize> = det
        .status
        .iter()
        .enumerate()
        .map(|(i, s)| (s.image.as_str(), i))
        .collect();
    det.views
        .sort_by_key(|v| order.get(v.name.as_str()).copied().unwrap_or(usize::MAX));
    Ok(added)
}
