//! Pose metrics as EventEgo3D++ reports them: MPJPE (mm, absolute: no root alignment, camera
//! frame) and PA-MPJPE (after a per-frame similarity Procrustes of the prediction onto the
//! truth: rotation with the reflection fixed, uniform scale, translation), per joint and per
//! action range.

use anyhow::{Result, ensure};
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use crate::body::skeleton::JOINTS;

/// The prediction aligned onto the truth by a similarity transform (Umeyama / Kabsch with
/// scale); `None` when the truth or prediction is degenerate (all points equal).
pub fn procrustes(pred: &[Vector3<f64>], truth: &[Vector3<f64>]) -> Option<Vec<Vector3<f64>>> {
    let n = pred.len() as f64;
    let mp = pred.iter().sum::<Vector3<f64>>() / n;
    let mt = truth.iter().sum::<Vector3<f64>>() / n;
    let var: f64 = pred.iter().map(|p| (p - mp).norm_squared()).sum();
    if var <= 0.0 {
        return None;
    }
    // K = sum (p - mp)(t - mt)^T.
    let k: Matrix3<f64> = pred
        .iter()
        .zip(truth)
        .map(|(p, t)| (p - mp) * (t - mt).transpose())
        .sum();
    // The rotation taking the prediction onto the truth: the nearest to K' (Umeyama).
    let r = *crate::geometry::nearest_rotation(&k.transpose())?.matrix();
    let scale = (r * k).trace() / var;
    let t = mt - scale * (r * mp);
    Some(pred.iter().map(|p| scale * (r * p) + t).collect())
}

/// Errors of one frame, millimetres: per joint (`None` where a joint is missing on either side)
/// and for the aligned prediction. Missing joints are left out of the alignment.
pub fn frame_errors(
    pred: &[Option<[f64; 3]>],
    truth: &[Option<[f64; 3]>],
) -> (Vec<Option<f64>>, Vec<Option<f64>>) {
    let both: Vec<usize> = (0..pred.len().min(truth.len()))
        .filter(|&j| pred[j].is_some() && truth[j].is_some())
        .collect();
    let p: Vec<Vector3<f64>> = both
        .iter()
        .map(|&j| Vector3::from(pred[j].expect("present")))
        .collect();
    let t: Vec<Vector3<f64>> = both
        .iter()
        .map(|&j| Vector3::from(truth[j].expect("present")))
        .collect();
    let mut abs = vec![None; truth.len()];
    let mut pa = vec![None; truth.len()];
    for (k, &j) in both.iter().enumerate() {
        abs[j] = Some((p[k] - t[k]).norm() * 1e3);
    }
    if both.len() >= 3
        && let Some(aligned) = procrustes(&p, &t)
    {
        for (k, &j) in both.iter().enumerate() {
            pa[j] = Some((aligned[k] - t[k]).norm() * 1e3);
        }
    }
    (abs, pa)
}

/// Means over a set of frames (NaN where nothing was scored).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Scores {
    /// Frames that scored at least one joint.
    pub frames: usize,
    /// Mean per-joint position error, millimetres.
    pub mpjpe_mm: f64,
    /// The same after Procrustes alignment per frame, millimetres.
    pub pa_mpjpe_mm: f64,
}

/// The evaluation of a sequence.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Mean over every joint of every frame.
    pub all: Scores,
    /// Per joint, in the network's order.
    pub per_joint: Vec<(String, Scores)>,
    /// Per action range, and the mean of the per-action means (how EE3D-R/W are scored).
    pub per_action: Vec<(String, Scores)>,
    /// The mean of the per-action scores, when there are actions.
    pub mean_of_actions: Option<Scores>,
}

/// The mean, NaN for no values (a metric with nothing to score).
fn mean(v: &[f64]) -> f64 {
    crate::util::mean(v).unwrap_or(f64::NAN)
}

/// The mean pose of `frames`: per joint, the mean of the frames that have it (`None` for a
/// joint no frame has). As a constant prediction it is the baseline a pose network must beat:
/// it knows where the body usually is in the camera frame and nothing of the input.
pub fn mean_pose(frames: &[Vec<Option<[f64; 3]>>]) -> Vec<Option<[f64; 3]>> {
    let joints = frames.iter().map(Vec::len).max().unwrap_or(0);
    (0..joints)
        .map(|j| {
            let (sum, n) = frames
                .iter()
                .filter_map(|f| f.get(j).copied().flatten())
                .fold(([0.0; 3], 0usize), |(s, n), p| {
                    ([s[0] + p[0], s[1] + p[1], s[2] + p[2]], n + 1)
                });
            (n > 0).then(|| sum.map(|x| x / n as f64))
        })
        .collect()
}

/// The mean-pose baseline: the mean pose of `train` ([`mean_pose`]) predicted for every frame
/// of `truth`, scored as [`evaluate`] scores predictions.
pub fn evaluate_mean_pose(
    train: &[Vec<Option<[f64; 3]>>],
    truth: &[Vec<Option<[f64; 3]>>],
    actions: &[(String, std::ops::Range<usize>)],
) -> Result<Report> {
    let mean = mean_pose(train);
    ensure!(
        mean.iter().any(Option::is_some),
        "no joint in the {} frames of the mean pose",
        train.len()
    );
    evaluate(&vec![mean; truth.len()], truth, actions)
}

/// For each ground-truth time, the index of the prediction nearest in time, if one lies within
/// `max_dt_us`. Times in microseconds; `pred_t` ascending.
pub fn match_by_time(pred_t: &[i64], truth_t: &[i64], max_dt_us: i64) -> Vec<Option<usize>> {
    truth_t
        .iter()
        .map(|t| {
            let i = pred_t.partition_point(|p| p < t);
            [i.checked_sub(1), (i < pred_t.len()).then_some(i)]
                .into_iter()
                .flatten()
                .min_by_key(|j| pred_t[*j].abs_diff(*t))
                .filter(|j| pred_t[*j].abs_diff(*t) <= max_dt_us.unsigned_abs())
        })
        .collect()
}

/// Evaluate `pred` against `truth` (frame by frame, 16 joints each). `actions`: name and
/// frame range (end exclusive).
pub fn evaluate(
    pred: &[Vec<Option<[f64; 3]>>],
    truth: &[Vec<Option<[f64; 3]>>],
    actions: &[(String, std::ops::Range<usize>)],
) -> Result<Report> {
    ensure!(
        pred.len() == truth.len(),
        "{} predicted frames for {} ground-truth frames",
        pred.len(),
        truth.len()
    );
    let errs: Vec<_> = pred
        .iter()
        .zip(truth)
        .map(|(p, t)| frame_errors(p, t))
        .collect();
    let scores = |frames: &mut dyn Iterator<Item = usize>, joint: Option<usize>| -> Scores {
        let (mut a, mut b, mut n) = (Vec::new(), Vec::new(), 0);
        // A frame counts where it scores at least one joint (a frame without a pose does not).
        for f in frames {
            let (abs, pa) = &errs[f];
            let before = a.len();
            for j in 0..abs.len() {
                if joint.is_some_and(|k| k != j) {
                    continue;
                }
                if let Some(e) = abs[j] {
                    a.push(e);
                }
                if let Some(e) = pa[j] {
                    b.push(e);
                }
            }
            n += usize::from(a.len() > before);
        }
        Scores {
            frames: n,
            mpjpe_mm: mean(&a),
            pa_mpjpe_mm: mean(&b),
        }
    };
    let n = truth.len();
    let per_action: Vec<(String, Scores)> = actions
        .iter()
        .map(|(name, r)| {
            ensure!(
                r.end <= n && r.start < r.end,
                "action '{name}' spans frames {r:?} of {n}"
            );
            Ok((name.clone(), scores(&mut r.clone(), None)))
        })
        .collect::<Result<_>>()?;
    let mean_of_actions = (!per_action.is_empty()).then(|| Scores {
        frames: per_action.iter().map(|a| a.1.frames).sum(),
        mpjpe_mm: mean(&per_action.iter().map(|a| a.1.mpjpe_mm).collect::<Vec<_>>()),
        pa_mpjpe_mm: mean(
            &per_action
                .iter()
                .map(|a| a.1.pa_mpjpe_mm)
                .collect::<Vec<_>>(),
        ),
    });
    Ok(Report {
        all: scores(&mut (0..n), None),
        per_joint: JOINTS
            .iter()
            .enumerate()
            .map(|(j, name)| (name.to_string(), scores(&mut (0..n), Some(j))))
            .collect(),
        per_action,
        mean_of_actions,
    })
}

#[cfg(test)]
mod tests {
    /// The mean pose takes each joint over the frames that have it.
    #[test]
    fn mean_pose_skips_missing_joints() {
        let frames = vec![
            vec![Some([1.0, 0.0, 0.0]), None],
            vec![Some([3.0, 2.0, 0.0]), Some([0.0, 0.0, 5.0])],
            vec![],
        ];
        let m = super::mean_pose(&frames);
        assert_eq!(m, vec![Some([2.0, 1.0, 0.0]), Some([0.0, 0.0, 5.0])]);
        assert!(super::mean_pose(&[]).is_empty());
    }

    #[test]
    fn nearest_prediction_in_time() {
        let m = super::match_by_time(&[0, 33, 66, 99], &[1, 50, 64, 200, -20], 10);
        assert_eq!(m, vec![Some(0), None, Some(2), None, None]);
        assert_eq!(super::match_by_time(&[], &[5], 10), vec![None]);
    }

    use super::*;
    use nalgebra::UnitQuaternion;

    fn skeleton() -> Vec<Option<[f64; 3]>> {
        (0..16)
            .map(|j| {
                let a = j as f64;
                Some([
                    0.1 * (a * 1.3).sin(),
                    0.05 * a - 0.3,
                    1.0 + 0.07 * (a * 0.7).cos(),
                ])
            })
            .collect()
    }

    #[test]
    fn hand_computed_cases() {
        let t = skeleton();
        // One joint 30 mm off: MPJPE 30 / 16 mm.
        let mut p = t.clone();
        p[5] = p[5].map(|q| [q[0] + 0.03, q[1], q[2]]);
        let r = evaluate(std::slice::from_ref(&p), std::slice::from_ref(&t), &[]).unwrap();
        assert!((r.all.mpjpe_mm - 30.0 / 16.0).abs() < 1e-9);
        assert!(r.all.pa_mpjpe_mm > 0.0);
        // The alignment minimises the squared error: never above the unaligned one.
        let (pv, tv): (Vec<Vector3<f64>>, Vec<Vector3<f64>>) = p
            .iter()
            .zip(&t)
            .map(|(a, b)| (Vector3::from(a.unwrap()), Vector3::from(b.unwrap())))
            .unzip();
        let aligned = procrustes(&pv, &tv).unwrap();
        let sq = |a: &[Vector3<f64>]| {
            a.iter()
                .zip(&tv)
                .map(|(x, y)| (x - y).norm_squared())
                .sum::<f64>()
        };
        assert!(sq(&aligned) < sq(&pv));
        assert!(
            (r.per_joint[5].1.mpjpe_mm - 30.0).abs() < 1e-9 && r.per_joint[4].1.mpjpe_mm == 0.0
        );
        // A similarity transform of the truth: PA-MPJPE 0, MPJPE by hand.
        let rot = UnitQuaternion::from_euler_angles(0.3, -0.2, 0.9);
        let s = 1.15;
        let off = Vector3::new(0.02, -0.01, 0.05);
        let p: Vec<Option<[f64; 3]>> = t
            .iter()
            .map(|q| {
                let v = s * (rot * Vector3::from(q.unwrap())) + off;
                Some([v.x, v.y, v.z])
            })
            .collect();
        let want: f64 = t
            .iter()
            .zip(&p)
            .map(|(a, b)| (Vector3::from(a.unwrap()) - Vector3::from(b.unwrap())).norm() * 1e3)
            .sum::<f64>()
            / 16.0;
        let r = evaluate(&[p], std::slice::from_ref(&t), &[]).unwrap();
        assert!(r.all.pa_mpjpe_mm < 1e-9, "{}", r.all.pa_mpjpe_mm);
        assert!((r.all.mpjpe_mm - want).abs() < 1e-9);
        // A mirror image is not a rotation: PA-MPJPE stays above 0.
        let m: Vec<Option<[f64; 3]>> = t.iter().map(|q| q.map(|v| [-v[0], v[1], v[2]])).collect();
        let r = evaluate(&[m], std::slice::from_ref(&t), &[]).unwrap();
        assert!(r.all.pa_mpjpe_mm > 1.0, "{}", r.all.pa_mpjpe_mm);
    }

    #[test]
    fn actions_and_missing_joints() {
        let t = skeleton();
        let off = |d: f64| -> Vec<Option<[f64; 3]>> {
            t.iter()
                .map(|q| q.map(|v| [v[0] + d, v[1], v[2]]))
                .collect()
        };
        // Frames 0-2 off by 10 mm, frame 3 by 40 mm; a missing joint is skipped.
        let mut pred = vec![off(0.01), off(0.01), off(0.01), off(0.04)];
        pred[1][7] = None;
        let truth = vec![t.clone(); 4];
        let acts = vec![("walk".to_string(), 0..3), ("jump".to_string(), 3..4)];
        let r = evaluate(&pred, &truth, &acts).unwrap();
        assert!((r.per_action[0].1.mpjpe_mm - 10.0).abs() < 1e-9);
        assert!((r.per_action[1].1.mpjpe_mm - 40.0).abs() < 1e-9);
        assert!((r.mean_of_actions.as_ref().unwrap().mpjpe_mm - 25.0).abs() < 1e-9);
        let all = (47.0 * 10.0 + 16.0 * 40.0) / 63.0;
        assert!((r.all.mpjpe_mm - all).abs() < 1e-9);
        assert!(r.all.pa_mpjpe_mm < 1e-9, "pure translations align away");
        assert!(evaluate(&pred[..3], &truth, &[]).is_err());
        assert!(evaluate(&pred, &truth, &[("x".into(), 2..9)]).is_err());
    }
}
