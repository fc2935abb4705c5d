//! The 16 joints of EventEgo3D++ (`../shared/reference/eventego3d-facts.md` section 3) and the
//! shipped mappings from SMPL-24 and BODY25 to them.

/// Joint names in the network's order.
pub const JOINTS: [&str; 16] = [
    "head",
    "neck",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
    "right_hip",
    "right_knee",
    "right_ankle",
    "right_foot",
    "left_hip",
    "left_knee",
    "left_ankle",
    "left_foot",
];

/// Parent of each joint in the bone loss (`None` for the head); the hips hang off the shoulders.
pub const BONE_PARENTS: [Option<usize>; 16] = [
    None,
    Some(0),
    Some(1),
    Some(2),
    Some(3),
    Some(1),
    Some(5),
    Some(6),
    Some(2),
    Some(8),
    Some(9),
    Some(10),
    Some(5),
    Some(12),
    Some(13),
    Some(14),
];

/// Parents of the 24 standard SMPL joints (`-1`: the pelvis root).
pub const SMPL_PARENTS: [i32; 24] = [
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
];

/// One of the 16 joints taken from a source skeleton: a joint, or the mean of several.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// One joint of the source skeleton, by index.
    Joint(usize),
    /// The mean of these source joints (a joint the source does not have).
    Mean(Vec<usize>),
}

/// A mapping from a source skeleton to the 16 joints.
#[derive(Debug, Clone, PartialEq)]
pub struct Mapping {
    /// The source skeleton's name (as `--mapping` takes it).
    pub name: &'static str,
    /// Joints in the source skeleton.
    pub source_joints: usize,
    /// Where each of the 16 joints comes from, in EventEgo3D++'s order.
    pub sources: [Source; 16],
}

/// SMPL-24 -> 16: "foot" is SMPL's toe base, "head" the skull base (joint 15).
pub fn smpl24() -> Mapping {
    let idx = [15, 12, 17, 19, 21, 16, 18, 20, 2, 5, 8, 11, 1, 4, 7, 10];
    Mapping {
        name: "smpl24",
        source_joints: 24,
        sources: idx.map(Source::Joint),
    }
}

/// BODY25 (OpenPose, EasyMocap's default) -> 16. BODY25 has no skull base: the head is the
/// mean of the two ears; the foot is the big toe.
pub fn body25() -> Mapping {
    use Source::{Joint, Mean};
    Mapping {
        name: "body25",
        source_joints: 25,
        sources: [
            Mean(vec![17, 18]),
            Joint(1),
            Joint(2),
            Joint(3),
            Joint(4),
            Joint(5),
            Joint(6),
            Joint(7),
            Joint(9),
            Joint(10),
            Joint(11),
            Joint(22),
            Joint(12),
            Joint(13),
            Joint(14),
            Joint(19),
        ],
    }
}

impl Mapping {
    /// The 16 joints of one frame of the source skeleton; a joint is `None` when any joint it
    /// is taken from is missing (`None` in the input, or confidence 0 upstream).
    pub fn apply(
        &self,
        source: &[Option<nalgebra::Point3<f64>>],
    ) -> anyhow::Result<[Option<nalgebra::Point3<f64>>; 16]> {
        anyhow::ensure!(
            source.len() == self.source_joints,
            "{} joints given, the {} skeleton has {}",
            source.len(),
            self.name,
            self.source_joints
        );
        Ok(std::array::from_fn(|j| match &self.sources[j] {
            Source::Joint(i) => source[*i],
            Source::Mean(ids) => {
                let pts: Option<Vec<_>> = ids.iter().map(|i| source[*i]).collect();
                pts.map(|p| {
                    nalgebra::Point3::from(
                        p.iter().map(|q| q.coords).sum::<nalgebra::Vector3<f64>>() / p.len() as f64,
                    )
                })
            }
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn smpl_mapping_is_the_published_one_and_bones_form_a_tree() {
        let m = smpl24();
        let src: Vec<Option<Point3<f64>>> = (0..24)
            .map(|i| Some(Point3::new(i as f64, 0.0, 0.0)))
            .collect();
        let out = m.apply(&src).unwrap();
        let got: Vec<usize> = out.iter().map(|p| p.unwrap().x as usize).collect();
        assert_eq!(
            got,
            [15, 12, 17, 19, 21, 16, 18, 20, 2, 5, 8, 11, 1, 4, 7, 10]
        );
        for (j, p) in BONE_PARENTS.iter().enumerate() {
            assert!(p.is_none_or(|p| p < j), "parent of {} after it", JOINTS[j]);
        }
        // Each mapped SMPL joint's SMPL parent chain reaches the pelvis.
        for i in 0..24i32 {
            let (mut k, mut steps) = (i, 0);
            while k >= 0 {
                k = SMPL_PARENTS[k as usize];
                steps += 1;
                assert!(steps <= 24);
            }
        }
    }

    #[test]
    fn missing_source_joints_mark_the_joint_missing_and_counts_are_checked() {
        let m = body25();
        let mut src: Vec<Option<Point3<f64>>> = (0..25)
            .map(|i| Some(Point3::new(i as f64, 1.0, 2.0)))
            .collect();
        src[18] = None; // left ear missing: no head
        src[4] = None; // right wrist
        let out = m.apply(&src).unwrap();
        assert!(out[0].is_none() && out[4].is_none());
        assert_eq!(out[1], Some(Point3::new(1.0, 1.0, 2.0)));
        src[18] = Some(Point3::new(18.0, 1.0, 2.0));
        assert_eq!(m.apply(&src).unwrap()[0], Some(Point3::new(17.5, 1.0, 2.0)));
        let e = m.apply(&src[..24]).unwrap_err().to_string();
        assert!(e.contains("24 joints given") && e.contains("body25"), "{e}");
    }
}
