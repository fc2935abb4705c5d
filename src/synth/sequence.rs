//! A synthetic mocap recording for the ground-truth stage: the procedural body walking and
//! moving its arms in a z-up world (EasyMocap `smpl/*.json` with `Rh`/`Th`), the headset camera
//! rigid with the body, the trajectory `M_WE` in `hmdkit track`'s format, and the model `.npz`.

use std::path::Path;

use anyhow::Result;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::body::{BodyOptions, headset_view, procedural_body};
use crate::body::easymocap::{SmplParams, write_smpl};
use crate::extrinsics::trajectory::{TrajectoryRow, write_trajectory};

/// Body pose and placement at frame `k` (30 fps): 24 axis-angle vectors, `Rh`, `Th`.
pub fn body_at(k: usize) -> (Vec<Vector3<f64>>, Vector3<f64>, Vector3<f64>) {
    let t = k as f64 / 30.0;
    let s = (std::f64::consts::TAU * 0.8 * t).sin();
    let mut pose = vec![Vector3::zeros(); 24];
    let down = std::f64::consts::FRAC_PI_2 * 0.8;
    pose[16] = Vector3::new(0.0, 0.3 * s, -down);
    pose[17] = Vector3::new(0.0, -0.3 * s, down);
    pose[18] = Vector3::new(0.0, -0.6 - 0.4 * s, 0.0);
    pose[19] = Vector3::new(0.0, 0.6 - 0.4 * s, 0.0);
    pose[1] = Vector3::new(-0.35 * s, 0.0, 0.0);
    pose[2] = Vector3::new(0.35 * s, 0.0, 0.0);
    pose[4] = Vector3::new(0.4 * (1.0 + s), 0.0, 0.0);
    pose[5] = Vector3::new(0.4 * (1.0 - s), 0.0, 0.0);
    pose[3] = Vector3::new(0.15 + 0.05 * s, 0.0, 0.0);
    // Standing in a z-up world (the model is y-up), turning slowly while walking forward.
    let stand = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3 * t);
    let rh = (turn * stand).scaled_axis();
    let th = Vector3::new(0.4 * t, 0.1 * (0.5 * t).sin(), 0.93);
    (pose, rh, th)
}

/// `T_world_from_body` of frame `k`: `x -> R(Rh) x + Th`.
pub fn t_world_from_body(k: usize) -> Isometry3<f64> {
    let (_, rh, th) = body_at(k);
    Isometry3::from_parts(Translation3::from(th), UnitQuaternion::from_scaled_axis(rh))
}

/// Write `dir/model.npz`, `dir/smpl/NNNNNN.json` and `dir/trajectory.csv` (`M_WE` with the
/// headset camera rigid with the body, `M_WC` through the studio's `M_CE`; frames listed in
/// `no_pose` get none).
pub fn write_sequence(dir: &Path, frames: usize, no_pose: &[usize]) -> Result<()> {
    let headsets: Vec<Isometry3<f64>> = (0..frames)
        .map(|k| headset_view() * t_world_from_body(k).inverse())
        .collect();
    write_smpl_files(dir, &headsets)?;
    let ce = crate::synth::studio::Studio::reference().t_event_from_head;
    let rows: Vec<TrajectoryRow> = headsets
        .iter()
        .enumerate()
        .map(|(k, we)| {
            let posed = !no_pose.contains(&k);
            TrajectoryRow {
                frame: k,
                name: format!("{k:06}"),
                time_s: k as f64 / 30.0,
                status: if posed { "solved" } else { "too_few_views" }.into(),
                views: vec![],
                residual_px: None,
                t_head_from_world: posed.then_some(ce.inverse() * we),
                t_event_from_world: posed.then_some(*we),
            }
        })
        .collect();
    write_trajectory(&dir.join("trajectory.csv"), &rows)
}

/// Write `dir/model.npz` and `dir/smpl/NNNNNN.json` of the procedural body moving as
/// [`body_at`], placed so that the headset at `t_event_from_world[k]` sees it from
/// [`headset_view`] (the body rigid with the headset).
pub fn write_smpl_files(dir: &Path, t_event_from_world: &[Isometry3<f64>]) -> Result<()> {
    let model = procedural_body(&BodyOptions::default());
    model.save(&dir.join("model.npz"))?;
    for (k, we) in t_event_from_world.iter().enumerate() {
        let (pose, _, _) = body_at(k);
        let world_from_body = we.inverse() * headset_view();
        let rh = world_from_body.rotation.scaled_axis();
        let th = world_from_body.translation.vector;
        let p = SmplParams {
            id: 0,
            rh: vec![rh.as_slice().to_vec()],
            th: vec![th.as_slice().to_vec()],
            poses: vec![pose.iter().flat_map(|w| [w.x, w.y, w.z]).collect()],
            shapes: vec![SHAPE.to_vec()],
        };
        write_smpl(&dir.join(format!("smpl/{k:06}.json")), &[p])?;
    }
    Ok(())
}

/// The body shape of the synthetic sequences.
pub const SHAPE: [f64; 10] = [0.3, -0.2, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
