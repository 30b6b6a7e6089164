//! Forward kinematics: every link's pose in the root link's frame.
//!
//! Joint values come as a plain `&[f64]` in an order fixed once by a
//! [`JointMap`] (for the project, the 22-vector contract), so the per-frame
//! work is one pass over the joints in the depth-first order the model
//! precomputed, with no name lookups.
//!
//! Joints the map does not name are held at 0 (the URDF zero pose). That is
//! what a hand-only or arm-only vector needs; a caller that wants every
//! joint named builds the map from [`RobotModel::movable_joint_names`].

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use crate::GeometryError;
use crate::robot_description::{Joint, JointKind, RobotModel};

/// An order of joint values: slot `i` of a value slice drives joint
/// `names()[i]`. Built for one model and checked against it on every use.
#[derive(Debug, Clone, PartialEq)]
pub struct JointMap {
    names: Vec<String>,
    joint_of_slot: Vec<usize>,
    /// Indexed by model joint index.
    slot_of_joint: Vec<Option<usize>>,
    model_signature: u64,
}

impl JointMap {
    /// Maps `names` (movable joints, each at most once) to slots 0, 1, ….
    pub fn new<S: AsRef<str>>(model: &RobotModel, names: &[S]) -> Result<Self, GeometryError> {
        let mut slot_of_joint = vec![None; model.joints().len()];
        let mut joint_of_slot = Vec::with_capacity(names.len());
        for (slot, name) in names.iter().enumerate() {
            let name = name.as_ref();
            let joint = model
                .joint_index(name)
                .ok_or_else(|| GeometryError::UnknownJoint(name.to_owned()))?;
            let kind = model.joints().get(joint).map(|j| j.kind);
            if kind == Some(JointKind::Fixed) {
                return Err(GeometryError::InvalidParameter {
                    name: "joint map".to_owned(),
                    reason: format!("joint {name:?} is fixed and takes no value"),
                });
            }
            match slot_of_joint.get_mut(joint) {
                Some(Some(_)) => {
                    return Err(GeometryError::InvalidParameter {
                        name: "joint map".to_owned(),
                        reason: format!("joint {name:?} is named twice"),
                    });
                }
                Some(entry) => *entry = Some(slot),
                None => return Err(GeometryError::UnknownJoint(name.to_owned())),
            }
            joint_of_slot.push(joint);
        }
        Ok(Self {
            names: names.iter().map(|n| n.as_ref().to_owned()).collect(),
            joint_of_slot,
            slot_of_joint,
            model_signature: model.kinematic_signature(),
        })
    }

    /// Every movable joint of `model`, in its depth-first order.
    pub fn all_movable(model: &RobotModel) -> Result<Self, GeometryError> {
        Self::new(model, &model.movable_joint_names())
    }

    /// Number of values a joint slice must have.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Joint name of each slot.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Model joint index of each slot.
    pub fn joint_of_slot(&self) -> &[usize] {
        &self.joint_of_slot
    }

    /// The slot that drives model joint `joint`, if any.
    pub fn slot_of_joint(&self, joint: usize) -> Option<usize> {
        self.slot_of_joint.get(joint).copied().flatten()
    }
}

/// Link poses for one joint configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkPoses {
    /// Indexed by link index; the root link's entry is the identity.
    pub base_from_link: Vec<Isometry3<f64>>,
}

/// The motion a joint adds at value `q` (rad or m), in the joint frame.
pub fn joint_motion(joint: &Joint, q: f64) -> Isometry3<f64> {
    match joint.kind {
        JointKind::Revolute | JointKind::Continuous => Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&joint.axis, q),
        ),
        JointKind::Prismatic => Isometry3::from_parts(
            Translation3::from(joint.axis.into_inner() * q),
            UnitQuaternion::identity(),
        ),
        JointKind::Fixed => Isometry3::identity(),
    }
}

/// Checks a joint slice against a map: length, then finiteness.
pub(crate) fn check_joint_values(
    values: &[f64],
    expected: usize,
    what: &str,
) -> Result<(), GeometryError> {
    if values.len() != expected {
        return Err(GeometryError::JointCount {
            expected,
            got: values.len(),
        });
    }
    if let Some(index) = values.iter().position(|v| !v.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: what.to_owned(),
            index,
        });
    }
    Ok(())
}

impl RobotModel {
    /// Every link's pose in the root frame for `values` ordered by `map`.
    /// Errors: a map built for another model, a wrong number of values
    /// ([`GeometryError::JointCount`]), a NaN or infinite value
    /// ([`GeometryError::NonFinite`]).
    pub fn forward_kinematics(
        &self,
        map: &JointMap,
        values: &[f64],
    ) -> Result<LinkPoses, GeometryError> {
        let mut base_from_link = Vec::with_capacity(self.links().len());
        self.forward_kinematics_into(map, values, &mut base_from_link)?;
        Ok(LinkPoses { base_from_link })
    }

    /// [`RobotModel::forward_kinematics`] into a caller-owned buffer, which
    /// is resized to the link count.
    pub fn forward_kinematics_into(
        &self,
        map: &JointMap,
        values: &[f64],
        base_from_link: &mut Vec<Isometry3<f64>>,
    ) -> Result<(), GeometryError> {
        if map.model_signature != self.kinematic_signature()
            || map.slot_of_joint.len() != self.joints().len()
        {
            return Err(GeometryError::InvalidParameter {
                name: "joint map".to_owned(),
                reason: format!("was built for another robot model than {:?}", self.name()),
            });
        }
        check_joint_values(values, map.len(), "joint vector")?;
        base_from_link.clear();
        base_from_link.resize(self.links().len(), Isometry3::identity());
        let joints = self.joints();
        for &j in self.joints_depth_first() {
            let Some(joint) = joints.get(j) else { continue };
            let q = map
                .slot_of_joint(j)
                .and_then(|slot| values.get(slot))
                .copied()
                .unwrap_or(0.0);
            let Some(base_from_parent) = base_from_link.get(joint.parent_link).copied() else {
                continue;
            };
            if let Some(child) = base_from_link.get_mut(joint.child_link) {
                *child = base_from_parent * joint.parent_from_joint * joint_motion(joint, q);
            }
        }
        Ok(())
    }

    /// Forward kinematics from `(joint name, value)` pairs; joints not
    /// named are held at 0.
    pub fn forward_kinematics_named<'a>(
        &self,
        values: impl IntoIterator<Item = (&'a str, f64)>,
    ) -> Result<LinkPoses, GeometryError> {
        let (names, q): (Vec<&str>, Vec<f64>) = values.into_iter().unzip();
        let map = JointMap::new(self, &names)?;
        self.forward_kinematics(&map, &q)
    }
}

impl LinkPoses {
    /// The pose of link `link`, or `None` for an index out of range.
    pub fn get(&self, link: usize) -> Option<&Isometry3<f64>> {
        self.base_from_link.get(link)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot_description::{LoadOptions, isometry_from_xyz_rpy};
    use nalgebra::{Point3, Vector3};

    /// base → (revolute about a tilted axis) → l1 → (prismatic) → l2
    ///   → (fixed) → l3, plus a continuous side branch l1 → s.
    const CHAIN: &str = r#"<robot name="chain">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="s"/>
  <joint name="r" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0.1 0.2 0.3" rpy="0.4 -0.5 0.6"/><axis xyz="1 1 0"/>
    <limit lower="-3" upper="3" velocity="1"/>
  </joint>
  <joint name="p" type="prismatic">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.5" rpy="0 1.5707963267948966 0"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" velocity="1"/>
  </joint>
  <joint name="f" type="fixed">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0.05 0 0" rpy="2.5 0 0"/>
  </joint>
  <joint name="c" type="continuous">
    <parent link="l1"/><child link="s"/>
    <origin xyz="0 -0.1 0" rpy="0 0 0.25"/><axis xyz="0 0 -1"/>
  </joint>
</robot>"#;

    fn chain() -> RobotModel {
        RobotModel::from_urdf_str(CHAIN, None, &LoadOptions::default()).unwrap()
    }

    #[test]
    fn matches_a_hand_multiplied_chain() {
        let model = chain();
        let map = JointMap::new(&model, &["p", "r", "c"]).unwrap();
        let (q_p, q_r, q_c) = (0.3, 0.8, -1.1);
        let poses = model.forward_kinematics(&map, &[q_p, q_r, q_c]).unwrap();

        let axis_r = nalgebra::Unit::new_normalize(Vector3::new(1.0, 1.0, 0.0));
        let base_from_l1 = isometry_from_xyz_rpy([0.1, 0.2, 0.3], [0.4, -0.5, 0.6])
            * Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&axis_r, q_r),
            );
        let base_from_l2 = base_from_l1
            * isometry_from_xyz_rpy([0.0, 0.0, 0.5], [0.0, std::f64::consts::FRAC_PI_2, 0.0])
            * Isometry3::translation(0.0, 0.0, q_p);
        let base_from_l3 = base_from_l2 * isometry_from_xyz_rpy([0.05, 0.0, 0.0], [2.5, 0.0, 0.0]);
        let base_from_s = base_from_l1
            * isometry_from_xyz_rpy([0.0, -0.1, 0.0], [0.0, 0.0, 0.25])
            * Isometry3::rotation(Vector3::new(0.0, 0.0, -q_c));

        let expected = [
            Isometry3::identity(),
            base_from_l1,
            base_from_l2,
            base_from_l3,
            base_from_s,
        ];
        for (link, want) in expected.iter().enumerate() {
            let got = poses.base_from_link[link];
            // Compare by their action on a few points.
            for p in [
                Point3::origin(),
                Point3::new(1.0, 0.0, 0.0),
                Point3::new(0.0, 0.3, -2.0),
            ] {
                assert!((got * p - want * p).norm() < 1e-12, "link {link}");
            }
        }

        // The prismatic joint moves l2 along its axis, expressed in base.
        let shifted = model
            .forward_kinematics(&map, &[q_p + 0.1, q_r, q_c])
            .unwrap();
        let along = base_from_l2.rotation * Vector3::z();
        let moved = shifted.base_from_link[2].translation.vector
            - poses.base_from_link[2].translation.vector;
        assert!((moved - along * 0.1).norm() < 1e-12);
    }

    #[test]
    fn unnamed_joints_stay_at_zero_and_names_work() {
        let model = chain();
        let only_r = JointMap::new(&model, &["r"]).unwrap();
        let all = JointMap::all_movable(&model).unwrap();
        assert_eq!(all.names(), ["r", "p", "c"]);
        let a = model.forward_kinematics(&only_r, &[0.5]).unwrap();
        let b = model.forward_kinematics(&all, &[0.5, 0.0, 0.0]).unwrap();
        assert_eq!(a, b);
        let c = model.forward_kinematics_named([("r", 0.5)]).unwrap();
        assert_eq!(a, c);
        let zero = model
            .forward_kinematics(&JointMap::new::<&str>(&model, &[]).unwrap(), &[])
            .unwrap();
        assert_eq!(zero.base_from_link[0], Isometry3::identity());
    }

    #[test]
    fn bad_values_and_maps_are_errors() {
        let model = chain();
        let map = JointMap::all_movable(&model).unwrap();
        assert!(matches!(
            model.forward_kinematics(&map, &[0.0; 2]),
            Err(GeometryError::JointCount {
                expected: 3,
                got: 2
            })
        ));
        assert!(matches!(
            model.forward_kinematics(&map, &[0.0, f64::NAN, 0.0]),
            Err(GeometryError::NonFinite { index: 1, .. })
        ));
        assert!(matches!(
            model.forward_kinematics(&map, &[0.0, 0.0, f64::INFINITY]),
            Err(GeometryError::NonFinite { index: 2, .. })
        ));
        assert!(matches!(
            JointMap::new(&model, &["nope"]),
            Err(GeometryError::UnknownJoint(_))
        ));
        assert!(JointMap::new(&model, &["f"]).is_err());
        assert!(JointMap::new(&model, &["r", "r"]).is_err());

        let other = RobotModel::from_urdf_str(
            &CHAIN.replace("name=\"c\"", "name=\"c2\""),
            None,
            &LoadOptions::default(),
        )
        .unwrap();
        assert!(matches!(
            other.forward_kinematics(&map, &[0.0; 3]),
            Err(GeometryError::InvalidParameter { .. })
        ));
    }
}
