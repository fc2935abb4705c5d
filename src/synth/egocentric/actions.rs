//! Procedural actions of the synthetic egocentric sequences (walk, wave, squat, kick, reach,
//! turn, sit, stand), for tests and demos: public motion archives are the user's to bring.
//!
//! A sequence plays its actions one after the other, each for [`ACTION_S`] seconds. Every
//! action's joint rotations are scaled by an envelope that is zero at the action's start and
//! end, so the body passes through the neutral standing pose between two actions and the
//! motion is smooth everywhere (no jump fires a burst of events). The body stands in a z-up
//! world (the model is y-up, facing +z); walking moves it along its heading and turning
//! changes the heading.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use anyhow::{Result, bail};
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::body::smpl::NUM_JOINTS;

/// Seconds each action lasts.
pub const ACTION_S: f64 = 2.0;

/// One procedural action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Walking forward, arms swinging.
    Walk,
    /// The right arm raised and waving.
    Wave,
    /// A squat, arms forward.
    Squat,
    /// A kick with the right leg.
    Kick,
    /// Both arms reaching forward and up.
    Reach,
    /// Turning on the spot by half a turn.
    Turn,
    /// Sitting down and standing up again (no chair is rendered).
    Sit,
    /// Standing still: a static scene, whose events are the sensor's noise alone.
    Stand,
}

impl Action {
    /// Every action, in the order of [`Action::name`].
    pub const ALL: [Action; 8] = [
        Action::Walk,
        Action::Wave,
        Action::Squat,
        Action::Kick,
        Action::Reach,
        Action::Turn,
        Action::Sit,
        Action::Stand,
    ];

    /// The action's name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Action::Walk => "walk",
            Action::Wave => "wave",
            Action::Squat => "squat",
            Action::Kick => "kick",
            Action::Reach => "reach",
            Action::Turn => "turn",
            Action::Sit => "sit",
            Action::Stand => "stand",
        }
    }

    /// Parse a comma-separated list such as `walk,wave`.
    pub fn parse_list(s: &str) -> Result<Vec<Action>> {
        let mut out = Vec::new();
        for name in s.split(',').map(str::trim) {
            match Action::ALL.iter().find(|a| a.name() == name) {
                Some(a) => out.push(*a),
                None => bail!(
                    "unknown action {name:?}; the procedural actions are {}",
                    Action::ALL.map(Action::name).join(", ")
                ),
            }
        }
        Ok(out)
    }
}

/// The body at one instant: 24 SMPL axis-angle vectors and EasyMocap's `Rh`, `Th`
/// (`x_world = R(Rh) x_model + Th`, metres).
#[derive(Debug, Clone)]
pub struct BodyPose {
    /// Joint rotations (joint 0 is the global orientation, zero here: `Rh` carries it).
    pub pose: Vec<Vector3<f64>>,
    /// Global rotation, axis-angle.
    pub rh: Vector3<f64>,
    /// Global translation, metres.
    pub th: Vector3<f64>,
}

/// A procedural motion: its actions, and the root's heading and position integrated along
/// them (tabulated every millisecond, since walking and turning add up over time).
pub struct Motion {
    actions: Vec<Action>,
    /// Per millisecond: heading (radians about world z) and floor position (x, y).
    root: Vec<(f64, [f64; 2])>,
}

const ROOT_DT_S: f64 = 1e-3;
/// Walking speed at the envelope's peak, metres per second.
const WALK_SPEED: f64 = 0.9;

/// Zero at both ends of an action, one in its middle, with zero slope at the ends.
fn envelope(s: f64) -> f64 {
    let e = (PI * s.clamp(0.0, 1.0)).sin();
    e * e
}

impl Motion {
    /// `actions` played in turn over `seconds`, cycling when the list is shorter.
    pub fn new(actions: &[Action], seconds: f64) -> Result<Self> {
        if actions.is_empty() {
            bail!("no action given");
        }
        if !(seconds.is_finite() && seconds > 0.0 && seconds <= 3600.0) {
            bail!("--seconds must be positive and at most 3600, got {seconds}");
        }
        let mut m = Self {
            actions: actions.to_vec(),
            root: Vec::new(),
        };
        let steps = (seconds / ROOT_DT_S).ceil() as usize + 2;
        let (mut heading, mut pos) = (0.0f64, [0.0f64; 2]);
        m.root.reserve(steps);
        for k in 0..steps {
            m.root.push((heading, pos));
            let t = (k as f64 + 0.5) * ROOT_DT_S;
            let (a, s) = m.at(t);
            let e = envelope(s);
            match a {
                Action::Walk => {
                    // Model +z (forward) is world -y after standing up; the heading turns it.
                    let v = WALK_SPEED * e * ROOT_DT_S;
                    pos[0] += v * heading.sin();
                    pos[1] -= v * heading.cos();
                }
                // Half a turn: the envelope integrates to ACTION_S / 2.
                Action::Turn => heading += PI / (ACTION_S / 2.0) * e * ROOT_DT_S,
                _ => {}
            }
        }
        Ok(m)
    }

    /// The action playing at `t_s` and the fraction of it played.
    fn at(&self, t_s: f64) -> (Action, f64) {
        let k = (t_s.max(0.0) / ACTION_S).floor();
        let a = self.actions[(k as usize) % self.actions.len()];
        (a, t_s.max(0.0) / ACTION_S - k)
    }

    /// The body at `t_s` seconds.
    pub fn pose_at(&self, t_s: f64) -> BodyPose {
        let (action, s) = self.at(t_s);
        let e = envelope(s);
        let local = t_s.max(0.0) - (t_s.max(0.0) / ACTION_S).floor() * ACTION_S;
        let mut r = neutral();
        let mut lift = 0.0; // pelvis height change, metres
        let mut back = 0.0; // pelvis shift backwards, metres
        match action {
            Action::Walk => {
                let w = (TAU * 0.9 * local).sin();
                r[1] = rx(-0.45 * w * e);
                r[2] = rx(0.45 * w * e);
                r[4] = rx(0.5 * (1.0 + w) * e);
                r[5] = rx(0.5 * (1.0 - w) * e);
                r[16] = rx(0.4 * w * e) * r[16];
                r[17] = rx(-0.4 * w * e) * r[17];
                r[3] = rx(0.08 * e);
                lift = -0.02 * e * (TAU * 1.8 * local).cos().abs();
            }
            Action::Wave => {
                r[17] = rz(-1.1 * e) * r[17].powf(1.0 - e);
                r[19] = ry((1.3 + 0.5 * (TAU * 2.0 * local).sin()) * e) * r[19];
                r[21] = rz(0.3 * (TAU * 2.0 * local).sin() * e);
            }
            Action::Squat => {
                r[1] = rx(-1.3 * e);
                r[2] = rx(-1.3 * e);
                r[4] = rx(2.0 * e);
                r[5] = rx(2.0 * e);
                r[7] = rx(-0.6 * e);
                r[8] = rx(-0.6 * e);
                r[3] = rx(0.35 * e);
                r[16] = rx(-1.3 * e) * r[16];
                r[17] = rx(-1.3 * e) * r[17];
                lift = -0.42 * e;
                back = 0.12 * e;
            }
            Action::Kick => {
                let k = (PI * s).sin().powi(4);
                r[2] = rx(-1.4 * k);
                r[5] = rx(0.9 * (PI * s).sin().powi(2) - 0.8 * k);
                r[1] = rx(0.1 * e);
                r[16] = rz(0.5 * e) * r[16];
                r[3] = rx(-0.15 * e);
            }
            Action::Reach => {
                // The hanging arm turned about the body's x axis: forward, then up.
                r[16] = rx(-2.0 * e) * r[16];
                r[17] = rx(-2.0 * e) * r[17];
                r[18] = ry(-0.3 * e) * r[18];
                r[19] = ry(0.3 * e) * r[19];
                r[6] = rx(-0.1 * e);
            }
            Action::Turn => {
                let w = (TAU * 1.5 * local).sin().max(0.0);
                r[1] = rx(-0.3 * w * e);
                r[4] = rx(0.6 * w * e);
                r[15] = ry(0.2 * e);
            }
            Action::Sit => {
                r[1] = rx(-1.5 * e);
                r[2] = rx(-1.5 * e);
                r[4] = rx(1.55 * e);
                r[5] = rx(1.55 * e);
                r[3] = rx(0.25 * e);
                r[18] = ry(0.5 * e) * r[18];
                r[19] = ry(-0.5 * e) * r[19];
                lift = -0.45 * e;
                back = 0.32 * e;
            }
            Action::Stand => {}
        }
        let (heading, pos) = self.root_at(t_s);
        // Stand the y-up model in the z-up world, then turn it about the vertical.
        let stand = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2);
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading);
        let q = turn * stand;
        // Backwards in the model frame is -z; standing height of the pelvis above the floor.
        let shift = q * Vector3::new(0.0, 0.0, -back);
        let th = Vector3::new(pos[0], pos[1], PELVIS_HEIGHT_M + lift) + shift;
        BodyPose {
            pose: r.iter().map(|r| r.scaled_axis()).collect(),
            rh: q.scaled_axis(),
            th,
        }
    }

    /// The root's heading and floor position at `t_s` (linear between table entries).
    fn root_at(&self, t_s: f64) -> (f64, [f64; 2]) {
        let x = (t_s.max(0.0) / ROOT_DT_S).min((self.root.len() - 2) as f64);
        let k = x.floor() as usize;
        let f = x - k as f64;
        let (a, b) = (self.root[k], self.root[k + 1]);
        (
            a.0 + f * (b.0 - a.0),
            [
                a.1[0] + f * (b.1[0] - a.1[0]),
                a.1[1] + f * (b.1[1] - a.1[1]),
            ],
        )
    }

    /// The body placed in the world at `t_s`: `T_world_from_model`.
    pub fn t_world_from_model(&self, t_s: f64) -> Isometry3<f64> {
        let p = self.pose_at(t_s);
        Isometry3::from_parts(
            Translation3::from(p.th),
            UnitQuaternion::from_scaled_axis(p.rh),
        )
    }
}

/// Height of the procedural body's pelvis above the floor when standing, metres (its ankles
/// are 0.86 m below the pelvis, the soles a few centimetres further).
pub const PELVIS_HEIGHT_M: f64 = 0.93;

/// Standing with the arms down and the elbows slightly bent.
fn neutral() -> Vec<Rotation3<f64>> {
    let down = FRAC_PI_2 * 0.85;
    let mut r = vec![Rotation3::identity(); NUM_JOINTS];
    r[16] = rz(-down);
    r[17] = rz(down);
    r[18] = ry(-0.25);
    r[19] = ry(0.25);
    r
}

fn rx(a: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::x_axis(), a)
}
fn ry(a: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::y_axis(), a)
}
fn rz(a: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), a)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every action is continuous (no jump between two milliseconds anywhere, across action
    /// boundaries too) and neutral at its ends.
    #[test]
    fn actions_are_smooth_and_meet_in_the_neutral_pose() {
        let m = Motion::new(&Action::ALL, 16.0).unwrap();
        let mut prev = m.pose_at(0.0);
        for k in 1..16_000 {
            let p = m.pose_at(k as f64 * 1e-3);
            let d = p
                .pose
                .iter()
                .zip(&prev.pose)
                .map(|(a, b)| (a - b).norm())
                .fold(0.0, f64::max);
            assert!(d < 0.02, "t {k} ms: a joint moved {d} rad in 1 ms");
            assert!((p.th - prev.th).norm() < 0.003, "t {k} ms: the root jumped");
            prev = p;
        }
        let n = neutral();
        for a in 0..8 {
            let p = m.pose_at(a as f64 * ACTION_S + 1e-6);
            for (j, w) in p.pose.iter().enumerate() {
                assert!(
                    (w - n[j].scaled_axis()).norm() < 1e-4,
                    "action {a} joint {j}"
                );
            }
        }
        // Walking moves the body, turning turns it by half a turn.
        let (h0, p0) = m.root_at(0.0);
        let (h1, p1) = m.root_at(ACTION_S);
        assert!(h0 == h1 && (p1[1] - p0[1]) < -0.5, "{p0:?} {p1:?}");
        let (h5, _) = m.root_at(5.0 * ACTION_S);
        let (h6, _) = m.root_at(6.0 * ACTION_S);
        assert!((h6 - h5 - PI).abs() < 1e-3, "{}", h6 - h5);
        assert!(Action::parse_list("walk, kick").unwrap() == [Action::Walk, Action::Kick]);
        assert!(Action::parse_list("jump").is_err());
    }
}
