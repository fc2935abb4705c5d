//! The hand-eye chain of the headset: `M_CE = M_E · M_F⁻¹ · M_H` (head board → event camera),
//! from floor-board poses in the event camera (`M_E = T_event_from_floor`) and floor and head
//! board poses in one external RGB camera (`M_F = T_rgb_from_floor`, `M_H = T_rgb_from_head`).
//! Several images are combined by a robust average on SE(3) with a consistency table.

use anyhow::{Result, bail, ensure};
use nalgebra::{Isometry3, Matrix4, Translation3, UnitQuaternion, Vector3, Vector4};
use serde::Serialize;

/// Deviation of one image's estimate from the combined one.
#[derive(Debug, Clone, Serialize)]
pub struct Consistency {
    pub image: String,
    /// Translation difference, mm, and rotation difference, degrees.
    pub translation_mm: f64,
    pub rotation_deg: f64,
    pub used: bool,
}

/// Thresholds for rejecting an image from the average.
#[derive(Debug, Clone, Serialize)]
pub struct AverageOptions {
    /// An estimate is rejected beyond `max(min, sigmas × median deviation)`.
    pub sigmas: f64,
    pub min_translation_mm: f64,
    pub min_rotation_deg: f64,
}

impl Default for AverageOptions {
    fn default() -> Self {
        Self {
            sigmas: 4.0,
            min_translation_mm: 5.0,
            min_rotation_deg: 0.5,
        }
    }
}

fn deviation(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d = a.inverse() * b;
    (
        d.translation.vector.norm() * 1e3,
        d.rotation.angle().to_degrees(),
    )
}

fn mean_of(poses: &[&Isometry3<f64>]) -> Isometry3<f64> {
    // Translation: mean; rotation: the chordal L2 mean (principal eigenvector of Σ q qᵀ).
    let t = poses
        .iter()
        .map(|p| p.translation.vector)
        .sum::<Vector3<f64>>()
        / poses.len() as f64;
    let mut m = Matrix4::<f64>::zeros();
    for p in poses {
        let q = p.rotation.coords;
        m += q * q.transpose();
    }
    let eig = m.symmetric_eigen();
    let (imax, _) = eig.eigenvalues.argmax();
    let q: Vector4<f64> = eig.eigenvectors.column(imax).into_owned();
    let rot = UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(q));
    Isometry3::from_parts(Translation3::from(t), rot)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Robust average of pose estimates: mean, reject outliers, mean of the rest.
pub fn robust_average(
    named: &[(String, Isometry3<f64>)],
    opts: &AverageOptions,
) -> Result<(Isometry3<f64>, Vec<Consistency>)> {
    ensure!(!named.is_empty(), "no pose to average");
    let mut used = vec![true; named.len()];
    // Start from the medoid (the estimate closest to all others), so that one outlier cannot
    // drag the reference; then alternate rejection and the mean of the rest.
    let score = |p: &Isometry3<f64>| -> f64 {
        named
            .iter()
            .map(|n| {
                let (t, r) = deviation(p, &n.1);
                t + 10.0 * r
            })
            .sum()
    };
    let mut mean = named
        .iter()
        .map(|n| n.1)
        .min_by(|a, b| score(a).total_cmp(&score(b)))
        .expect("not empty");
    for _ in 0..4 {
        let devs: Vec<(f64, f64)> = named.iter().map(|n| deviation(&mean, &n.1)).collect();
        let mut tm: Vec<f64> = devs.iter().map(|d| d.0).collect();
        let mut rm: Vec<f64> = devs.iter().map(|d| d.1).collect();
        let thr_t = (opts.sigmas * median(&mut tm)).max(opts.min_translation_mm);
        let thr_r = (opts.sigmas * median(&mut rm)).max(opts.min_rotation_deg);
        let next: Vec<bool> = devs.iter().map(|d| d.0 <= thr_t && d.1 <= thr_r).collect();
        if next.iter().all(|u| !u) {
            bail!(
                "the estimates disagree with each other beyond {thr_t:.1} mm / {thr_r:.2} deg: no consistent subset"
            );
        }
        let changed = next != used;
        used = next;
        mean = mean_of(
            &named
                .iter()
                .zip(&used)
                .filter(|(_, u)| **u)
                .map(|(n, _)| &n.1)
                .collect::<Vec<_>>(),
        );
        if !changed {
            break;
        }
    }
    let table = named
        .iter()
        .zip(&used)
        .map(|(n, u)| {
            let (t, r) = deviation(&mean, &n.1);
            Consistency {
                image: n.0.clone(),
                translation_mm: t,
                rotation_deg: r,
                used: *u,
            }
        })
        .collect();
    Ok((mean, table))
}

/// The result of `hmdkit handeye`.
#[derive(Debug, Clone)]
pub struct HandEye {
    /// `M_CE = T_event_from_head`.
    pub t_event_from_head: Isometry3<f64>,
    /// `M_E = T_event_from_floor` (combined over the event frames).
    pub t_event_from_floor: Isometry3<f64>,
    /// `M_F⁻¹ · M_H = T_floor_from_head` (combined over the RGB images).
    pub t_floor_from_head: Isometry3<f64>,
    /// `M_F`, `M_H` of the RGB image closest to the combined `T_floor_from_head`.
    pub t_rgb_from_floor: Isometry3<f64>,
    pub t_rgb_from_head: Isometry3<f64>,
    pub event_table: Vec<Consistency>,
    pub rgb_table: Vec<Consistency>,
}

/// Combine the board poses into the hand-eye chain.
pub fn handeye(
    event_floor: &[(String, Isometry3<f64>)],
    rgb_floor_head: &[(String, Isometry3<f64>, Isometry3<f64>)],
    opts: &AverageOptions,
) -> Result<HandEye> {
    ensure!(
        !event_floor.is_empty(),
        "no event-camera frame with the floor board"
    );
    ensure!(!rgb_floor_head.is_empty(), "no RGB image with both boards");
    let (m_e, event_table) = robust_average(event_floor, opts)?;
    let rel: Vec<(String, Isometry3<f64>)> = rgb_floor_head
        .iter()
        .map(|(n, f, h)| (n.clone(), f.inverse() * h))
        .collect();
    let (f_h, rgb_table) = robust_average(&rel, opts)?;
    let best = rgb_table
        .iter()
        .enumerate()
        .filter(|(_, c)| c.used)
        .min_by(|a, b| {
            (a.1.translation_mm + a.1.rotation_deg * 10.0)
                .total_cmp(&(b.1.translation_mm + b.1.rotation_deg * 10.0))
        })
        .map(|(i, _)| i)
        .expect("at least one used");
    Ok(HandEye {
        t_event_from_head: m_e * f_h,
        t_event_from_floor: m_e,
        t_floor_from_head: f_h,
        t_rgb_from_floor: rgb_floor_head[best].1,
        t_rgb_from_head: rgb_floor_head[best].2,
        event_table,
        rgb_table,
    })
}
