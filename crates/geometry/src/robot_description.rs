//! A robot's kinematic tree and link geometry, read from URDF.
//!
//! Parsing is urdf-rs's; everything after it is ours: the tree is checked
//! (one root, no unknown links, no link with two parents, no cycles, unique
//! names) and put in a depth-first order once, so that forward kinematics is
//! a single pass. Mesh files are found without ROS: urdf-rs's
//! `expand_package_path` shells out to `rospack` and panics without it.
//!
//! Link and joint indices are positions in [`RobotModel::links`] and
//! [`RobotModel::joints`], which keep the URDF's order.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::GeometryError;
use crate::mesh::TriangleMesh;
use crate::surface_sampling::Shape;

/// Which of a link's geometry lists to load.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GeometrySource {
    /// `<visual>`: what the authors sample hand clouds from.
    #[default]
    Visual,
    /// `<collision>`: coarser, usually primitives.
    Collision,
    /// Kinematics only; no mesh file is opened.
    None,
}

/// How to load a URDF.
#[derive(Debug, Clone, Default)]
pub struct LoadOptions {
    pub geometry: GeometrySource,
    /// Folders of ROS packages, by package name: `package://NAME/rest`
    /// resolves to `root/rest` for the entry named `NAME`. Packages not
    /// listed are looked for around the URDF's folder (see
    /// [`RobotModel::from_urdf_str`]).
    pub package_roots: Vec<(String, PathBuf)>,
}

/// The joint types the kinematics handles. Floating, planar and spherical
/// joints are rejected at load: the joint vector has one value per joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    Revolute,
    Continuous,
    Prismatic,
    Fixed,
}

impl JointKind {
    pub fn is_movable(self) -> bool {
        self != Self::Fixed
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Revolute => "revolute",
            Self::Continuous => "continuous",
            Self::Prismatic => "prismatic",
            Self::Fixed => "fixed",
        }
    }
}

/// Position limits (rad or m), effort (N·m or N) and velocity (rad/s or m/s)
/// as the URDF states them. A continuous joint has infinite position limits;
/// a fixed joint has all zeros.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub lower: f64,
    pub upper: f64,
    pub effort: f64,
    pub velocity: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    pub parent_link: usize,
    pub child_link: usize,
    /// The joint frame in the parent link's frame at q = 0 (URDF `<origin>`).
    pub parent_from_joint: Isometry3<f64>,
    /// Unit axis in the joint frame (URDF `<axis>`, normalised).
    pub axis: Unit<Vector3<f64>>,
    pub limits: JointLimits,
}

/// One `<visual>` or `<collision>` element of a link.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkGeometry {
    /// The element's `<origin>`; the shape is centred here. A mesh's
    /// `scale` is already applied to its vertices.
    pub link_from_geometry: Isometry3<f64>,
    pub shape: Shape,
    /// Where the shape came from, for messages: the mesh path, or the
    /// primitive's kind.
    pub source: String,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Link {
    pub name: String,
    /// `None` for the root link only.
    pub parent_joint: Option<usize>,
    /// Child joints in URDF order.
    pub child_joints: Vec<usize>,
    pub geometry: Vec<LinkGeometry>,
}

/// A validated kinematic tree.
#[derive(Debug, Clone)]
pub struct RobotModel {
    name: String,
    links: Vec<Link>,
    joints: Vec<Joint>,
    root_link: usize,
    /// Every joint once, each after its parent link's own parent joint:
    /// depth-first from the root, children in URDF order.
    joints_depth_first: Vec<usize>,
    link_by_name: HashMap<String, usize>,
    joint_by_name: HashMap<String, usize>,
    /// Hash of the tree's names and shape, so that a joint map built for one
    /// model is refused by another instead of driving the wrong joints.
    kinematic_signature: u64,
}

/// The project's own UR5 + LEAP Hand (right) description: primitives only,
/// so it needs no files at run time.
pub const BUILTIN_URDF: &str = include_str!("../../../assets/robot/ur5_leap_right.urdf");

/// Rigid transform from URDF `xyz` (m) and `rpy` (rad). URDF's rpy are
/// fixed-axis roll about x, then pitch about y, then yaw about z:
/// R = Rz(yaw)·Ry(pitch)·Rx(roll).
pub fn isometry_from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    // nalgebra's from_euler_angles applies roll, then pitch, then yaw about
    // the fixed axes, which is exactly URDF's convention.
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

fn urdf_error(what: String, reason: impl Into<String>) -> GeometryError {
    GeometryError::Urdf {
        what,
        reason: reason.into(),
    }
}

impl RobotModel {
    /// Loads a URDF file; relative mesh paths resolve against its folder.
    pub fn from_urdf_file(path: &Path, options: &LoadOptions) -> Result<Self, GeometryError> {
        let xml = std::fs::read_to_string(path).map_err(|source| GeometryError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let base_dir = path.parent().unwrap_or(Path::new(""));
        Self::from_urdf_str(&xml, Some(base_dir), options)
    }

    /// Loads a URDF from a string.
    ///
    /// Mesh `filename`s resolve as follows:
    /// - a plain path: relative to `base_dir` (the URDF's folder);
    /// - `file://PATH`: `PATH`, relative ones again against `base_dir`;
    /// - `package://NAME/REST`: `ROOT/REST` when `options.package_roots`
    ///   names `NAME`; otherwise, walking up from `base_dir`, the first of
    ///   `DIR/REST` where `DIR` is named `NAME`, or `DIR/NAME/REST`, that
    ///   exists; finally `base_dir/REST` (URDFs often ship inside their own
    ///   package folder under another name).
    ///
    /// With `base_dir` `None`, only absolute paths and listed packages
    /// resolve.
    pub fn from_urdf_str(
        xml: &str,
        base_dir: Option<&Path>,
        options: &LoadOptions,
    ) -> Result<Self, GeometryError> {
        let robot = urdf_rs::read_from_string(xml)
            .map_err(|e| urdf_error("document".to_owned(), e.to_string()))?;
        Self::from_parsed(&robot, base_dir, options)
    }

    /// The robot of the URDF at `urdf`, or the built-in one when `None`.
    pub fn from_urdf_file_or_builtin(
        urdf: Option<&Path>,
        options: &LoadOptions,
    ) -> Result<Self, GeometryError> {
        match urdf {
            Some(path) => Self::from_urdf_file(path, options),
            None => Self::builtin(),
        }
    }

    /// The built-in UR5 + LEAP Hand ([`BUILTIN_URDF`]) with visual geometry.
    pub fn builtin() -> Result<Self, GeometryError> {
        Self::from_urdf_str(BUILTIN_URDF, None, &LoadOptions::default())
    }

    fn from_parsed(
        robot: &urdf_rs::Robot,
        base_dir: Option<&Path>,
        options: &LoadOptions,
    ) -> Result<Self, GeometryError> {
        if robot.links.is_empty() {
            return Err(GeometryError::Empty {
                what: "URDF link list".to_owned(),
            });
        }
        let mut link_by_name = HashMap::with_capacity(robot.links.len());
        for (index, link) in robot.links.iter().enumerate() {
            if link_by_name.insert(link.name.clone(), index).is_some() {
                return Err(urdf_error(
                    format!("link {:?}", link.name),
                    "duplicate link name",
                ));
            }
        }
        let mut joint_by_name = HashMap::with_capacity(robot.joints.len());
        let mut joints = Vec::with_capacity(robot.joints.len());
        for (index, joint) in robot.joints.iter().enumerate() {
            if joint_by_name.insert(joint.name.clone(), index).is_some() {
                return Err(urdf_error(
                    format!("joint {:?}", joint.name),
                    "duplicate joint name",
                ));
            }
            joints.push(convert_joint(joint, &link_by_name)?);
        }

        let mut links: Vec<Link> = robot
            .links
            .iter()
            .map(|link| Link {
                name: link.name.clone(),
                parent_joint: None,
                child_joints: Vec::new(),
                geometry: Vec::new(),
            })
            .collect();
        for (index, joint) in joints.iter().enumerate() {
            let child = &mut links[joint.child_link];
            if let Some(first) = child.parent_joint {
                return Err(urdf_error(
                    format!("link {:?}", child.name),
                    format!(
                        "has two parent joints, {:?} and {:?}",
                        robot.joints[first].name, joint.name
                    ),
                ));
            }
            child.parent_joint = Some(index);
            links[joint.parent_link].child_joints.push(index);
        }

        let roots: Vec<usize> = (0..links.len())
            .filter(|&i| links[i].parent_joint.is_none())
            .collect();
        let mut visited = vec![false; links.len()];
        let mut joints_depth_first = Vec::with_capacity(joints.len());
        for &root in &roots {
            visit_depth_first(&links, &joints, root, &mut visited, &mut joints_depth_first);
        }
        if let Some(stray) = visited.iter().position(|&seen| !seen) {
            let on_cycle = link_on_cycle(&links, &joints, stray);
            return Err(urdf_error(
                format!("link {:?}", links[on_cycle].name),
                "is part of a kinematic cycle",
            ));
        }
        let root_link = match roots.as_slice() {
            [root] => *root,
            _ => {
                let names: Vec<&str> = roots.iter().map(|&i| links[i].name.as_str()).collect();
                return Err(urdf_error(
                    "tree".to_owned(),
                    format!(
                        "expected exactly one root link, found {}: {names:?}",
                        roots.len()
                    ),
                ));
            }
        };

        let mut meshes = MeshCache::default();
        for (link, source) in links.iter_mut().zip(&robot.links) {
            let elements: Vec<(&urdf_rs::Pose, &urdf_rs::Geometry)> = match options.geometry {
                GeometrySource::Visual => source
                    .visual
                    .iter()
                    .map(|v| (&v.origin, &v.geometry))
                    .collect(),
                GeometrySource::Collision => source
                    .collision
                    .iter()
                    .map(|c| (&c.origin, &c.geometry))
                    .collect(),
                GeometrySource::None => Vec::new(),
            };
            for (origin, geometry) in elements {
                let link_from_geometry =
                    checked_pose(origin, || format!("link {:?} geometry origin", link.name))?;
                let (shape, label) =
                    convert_geometry(geometry, &link.name, base_dir, options, &mut meshes)?;
                link.geometry.push(LinkGeometry {
                    link_from_geometry,
                    shape,
                    source: label,
                });
            }
        }

        let kinematic_signature = signature_of(&links, &joints);
        Ok(Self {
            name: robot.name.clone(),
            links,
            joints,
            root_link,
            joints_depth_first,
            link_by_name,
            joint_by_name,
            kinematic_signature,
        })
    }

    pub(crate) fn kinematic_signature(&self) -> u64 {
        self.kinematic_signature
    }

    /// The `<robot name>`.
    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn links(&self) -> &[Link] {
        &self.links
    }

    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    pub fn root_link(&self) -> usize {
        self.root_link
    }

    pub fn root_link_name(&self) -> &str {
        self.links
            .get(self.root_link)
            .map_or("", |l| l.name.as_str())
    }

    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.link_by_name.get(name).copied()
    }

    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joint_by_name.get(name).copied()
    }

    /// The link called `name`, or [`GeometryError::UnknownLink`].
    pub fn link(&self, name: &str) -> Result<&Link, GeometryError> {
        self.link_index(name)
            .and_then(|i| self.links.get(i))
            .ok_or_else(|| GeometryError::UnknownLink(name.to_owned()))
    }

    /// The joint called `name`, or [`GeometryError::UnknownJoint`].
    pub fn joint(&self, name: &str) -> Result<&Joint, GeometryError> {
        self.joint_index(name)
            .and_then(|i| self.joints.get(i))
            .ok_or_else(|| GeometryError::UnknownJoint(name.to_owned()))
    }

    /// Link names in URDF order (index = link index).
    pub fn link_names(&self) -> Vec<&str> {
        self.links.iter().map(|l| l.name.as_str()).collect()
    }

    /// All joints, parents before children (depth-first from the root,
    /// children in URDF order). Forward kinematics runs in this order.
    pub fn joints_depth_first(&self) -> &[usize] {
        &self.joints_depth_first
    }

    /// Names of the revolute, continuous and prismatic joints in depth-first
    /// order, the order pytorch_kinematics (and so the authors' FK input)
    /// uses. For the LEAP Hand this puts joint 1 before joint 0 on each
    /// finger.
    pub fn movable_joint_names(&self) -> Vec<&str> {
        self.joints_depth_first
            .iter()
            .filter_map(|&j| self.joints.get(j))
            .filter(|j| j.kind.is_movable())
            .map(|j| j.name.as_str())
            .collect()
    }

    /// Limits of the joint called `name`.
    pub fn joint_limits(&self, name: &str) -> Result<JointLimits, GeometryError> {
        self.joint(name).map(|j| j.limits)
    }

    /// Child links of `link`, in URDF order of their joints; empty for an
    /// index out of range.
    pub fn child_links(&self, link: usize) -> Vec<usize> {
        self.links.get(link).map_or_else(Vec::new, |l| {
            l.child_joints
                .iter()
                .filter_map(|&j| self.joints.get(j))
                .map(|j| j.child_link)
                .collect()
        })
    }

    /// `link` and every link below it, depth-first (children in URDF order).
    pub fn subtree_links(&self, link: usize) -> Vec<usize> {
        let mut subtree = Vec::new();
        if link >= self.links.len() {
            return subtree;
        }
        let mut stack = vec![link];
        while let Some(current) = stack.pop() {
            subtree.push(current);
            let children = self.child_links(current);
            stack.extend(children.into_iter().rev());
        }
        subtree
    }

    /// [`RobotModel::subtree_links`] of the link called `name`.
    pub fn subtree_links_by_name(&self, name: &str) -> Result<Vec<usize>, GeometryError> {
        let link = self
            .link_index(name)
            .ok_or_else(|| GeometryError::UnknownLink(name.to_owned()))?;
        Ok(self.subtree_links(link))
    }

    /// The joints on the path from the root down to `link`, root side first.
    pub fn joints_above(&self, link: usize) -> Vec<usize> {
        let mut path = Vec::new();
        let mut current = link;
        // Bounded by the joint count: the tree was checked for cycles, and the
        // bound keeps a future bug from looping forever.
        for _ in 0..=self.joints.len() {
            let Some(joint) = self.links.get(current).and_then(|l| l.parent_joint) else {
                break;
            };
            path.push(joint);
            match self.joints.get(joint) {
                Some(j) => current = j.parent_link,
                None => break,
            }
        }
        path.reverse();
        path
    }
}

fn signature_of(links: &[Link], joints: &[Joint]) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut hasher = std::hash::DefaultHasher::new();
    for link in links {
        link.name.hash(&mut hasher);
    }
    for joint in joints {
        (
            &joint.name,
            joint.kind.name(),
            joint.parent_link,
            joint.child_link,
        )
            .hash(&mut hasher);
    }
    hasher.finish()
}

fn visit_depth_first(
    links: &[Link],
    joints: &[Joint],
    root: usize,
    visited: &mut [bool],
    joint_order: &mut Vec<usize>,
) {
    // Entries are (link, joint that reached it).
    let mut stack: Vec<(usize, Option<usize>)> = vec![(root, None)];
    while let Some((link, via)) = stack.pop() {
        if visited[link] {
            continue;
        }
        visited[link] = true;
        if let Some(joint) = via {
            joint_order.push(joint);
        }
        for &joint in links[link].child_joints.iter().rev() {
            stack.push((joints[joint].child_link, Some(joint)));
        }
    }
}

/// A link on the cycle that `start` (a link unreachable from any root) hangs
/// from: following parents from an unreachable link must end in a loop,
/// since every link on the way has exactly one parent.
fn link_on_cycle(links: &[Link], joints: &[Joint], start: usize) -> usize {
    let mut seen = vec![false; links.len()];
    let mut current = start;
    while !seen[current] {
        seen[current] = true;
        match links[current].parent_joint {
            Some(joint) => current = joints[joint].parent_link,
            None => return start,
        }
    }
    current
}

fn checked_pose(
    pose: &urdf_rs::Pose,
    what: impl Fn() -> String,
) -> Result<Isometry3<f64>, GeometryError> {
    if pose
        .xyz
        .iter()
        .chain(pose.rpy.iter())
        .any(|v| !v.is_finite())
    {
        return Err(urdf_error(what(), "origin has a non-finite value"));
    }
    Ok(isometry_from_xyz_rpy(pose.xyz.0, pose.rpy.0))
}

fn convert_joint(
    joint: &urdf_rs::Joint,
    link_by_name: &HashMap<String, usize>,
) -> Result<Joint, GeometryError> {
    let what = || format!("joint {:?}", joint.name);
    let kind = match joint.joint_type {
        urdf_rs::JointType::Revolute => JointKind::Revolute,
        urdf_rs::JointType::Continuous => JointKind::Continuous,
        urdf_rs::JointType::Prismatic => JointKind::Prismatic,
        urdf_rs::JointType::Fixed => JointKind::Fixed,
        ref other => {
            return Err(urdf_error(
                what(),
                format!(
                    "type {other:?} is not supported (revolute, continuous, prismatic and fixed are)"
                ),
            ));
        }
    };
    let parent_link = *link_by_name.get(&joint.parent.link).ok_or_else(|| {
        urdf_error(
            what(),
            format!("unknown parent link {:?}", joint.parent.link),
        )
    })?;
    let child_link = *link_by_name
        .get(&joint.child.link)
        .ok_or_else(|| urdf_error(what(), format!("unknown child link {:?}", joint.child.link)))?;
    if parent_link == child_link {
        return Err(urdf_error(
            format!("link {:?}", joint.child.link),
            format!(
                "is part of a kinematic cycle (joint {:?} is its own parent)",
                joint.name
            ),
        ));
    }
    let parent_from_joint = checked_pose(&joint.origin, || format!("joint {:?}", joint.name))?;
    let axis_xyz = Vector3::from(joint.axis.xyz.0);
    let axis = if kind.is_movable() {
        if axis_xyz.iter().any(|v| !v.is_finite()) {
            return Err(urdf_error(what(), "axis has a non-finite value"));
        }
        Unit::try_new(axis_xyz, 1e-12).ok_or_else(|| urdf_error(what(), "axis is zero"))?
    } else {
        // A fixed joint's axis never moves anything; URDF lets it be anything.
        Unit::try_new(axis_xyz, 1e-12).unwrap_or_else(Vector3::x_axis)
    };
    let urdf_limit = &joint.limit;
    let limits = match kind {
        JointKind::Fixed => JointLimits {
            lower: 0.0,
            upper: 0.0,
            effort: 0.0,
            velocity: 0.0,
        },
        JointKind::Continuous => JointLimits {
            lower: f64::NEG_INFINITY,
            upper: f64::INFINITY,
            effort: urdf_limit.effort,
            velocity: urdf_limit.velocity,
        },
        JointKind::Revolute | JointKind::Prismatic => {
            if urdf_limit.lower.is_nan()
                || urdf_limit.upper.is_nan()
                || urdf_limit.lower > urdf_limit.upper
            {
                return Err(urdf_error(
                    what(),
                    format!(
                        "limits lower {} upper {} are not an interval",
                        urdf_limit.lower, urdf_limit.upper
                    ),
                ));
            }
            JointLimits {
                lower: urdf_limit.lower,
                upper: urdf_limit.upper,
                effort: urdf_limit.effort,
                velocity: urdf_limit.velocity,
            }
        }
    };
    Ok(Joint {
        name: joint.name.clone(),
        kind,
        parent_link,
        child_link,
        parent_from_joint,
        axis,
        limits,
    })
}

/// Meshes already loaded, by resolved path and scale: URDFs reuse one
/// finger mesh on every finger, and the files can be megabytes.
#[derive(Default)]
struct MeshCache {
    loaded: HashMap<(PathBuf, [u64; 3]), TriangleMesh>,
}

fn convert_geometry(
    geometry: &urdf_rs::Geometry,
    link_name: &str,
    base_dir: Option<&Path>,
    options: &LoadOptions,
    meshes: &mut MeshCache,
) -> Result<(Shape, String), GeometryError> {
    let shape = match geometry {
        urdf_rs::Geometry::Box { size } => Shape::Box {
            size: Vector3::from(size.0),
        },
        urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
            radius: *radius,
            length: *length,
        },
        urdf_rs::Geometry::Capsule { radius, length } => Shape::Capsule {
            radius: *radius,
            length: *length,
        },
        urdf_rs::Geometry::Sphere { radius } => Shape::Sphere { radius: *radius },
        urdf_rs::Geometry::Mesh { filename, scale } => {
            let path = resolve_mesh_path(filename, link_name, base_dir, options)?;
            let label = path.display().to_string();
            if !path.is_file() {
                return Err(GeometryError::Mesh {
                    path: label,
                    reason: format!(
                        "link {link_name:?}: mesh file not found (URDF filename {filename:?})"
                    ),
                });
            }
            let scale = scale.map_or_else(crate::mesh::unit_scale, |s| Vector3::from(s.0));
            let key = (
                path.clone(),
                [scale.x.to_bits(), scale.y.to_bits(), scale.z.to_bits()],
            );
            let mesh = match meshes.loaded.get(&key) {
                Some(mesh) => mesh.clone(),
                None => {
                    let mesh = TriangleMesh::from_file(&path, &scale).map_err(|e| match e {
                        GeometryError::Mesh { path, reason } => GeometryError::Mesh {
                            path,
                            reason: format!("link {link_name:?}: {reason}"),
                        },
                        other => other,
                    })?;
                    meshes.loaded.insert(key, mesh.clone());
                    mesh
                }
            };
            return Ok((Shape::Mesh(mesh), label));
        }
    };
    shape.validate().map_err(|e| {
        urdf_error(
            format!("link {link_name:?}"),
            format!("{} geometry: {e}", shape.kind()),
        )
    })?;
    let label = shape.kind().to_owned();
    Ok((shape, label))
}

fn resolve_mesh_path(
    filename: &str,
    link_name: &str,
    base_dir: Option<&Path>,
    options: &LoadOptions,
) -> Result<PathBuf, GeometryError> {
    let unresolved = |reason: String| GeometryError::Mesh {
        path: filename.to_owned(),
        reason: format!("link {link_name:?}: {reason}"),
    };
    if let Some(rest) = filename.strip_prefix("package://") {
        let (package, relative) = rest.split_once('/').ok_or_else(|| {
            unresolved("package URI has no path after the package name".to_owned())
        })?;
        if let Some((_, root)) = options
            .package_roots
            .iter()
            .find(|(name, _)| name == package)
        {
            return Ok(root.join(relative));
        }
        let base = base_dir.ok_or_else(|| {
            unresolved(format!(
                "package {package:?} is not in LoadOptions::package_roots and there is no URDF folder to search"
            ))
        })?;
        for dir in base.ancestors() {
            let candidates = [
                (dir.file_name().and_then(|n| n.to_str()) == Some(package))
                    .then(|| dir.join(relative)),
                Some(dir.join(package).join(relative)),
            ];
            if let Some(found) = candidates.into_iter().flatten().find(|p| p.is_file()) {
                return Ok(found);
            }
        }
        let beside = base.join(relative);
        if beside.is_file() {
            return Ok(beside);
        }
        return Err(unresolved(format!(
            "package {package:?} not found above {} (give its folder in LoadOptions::package_roots)",
            base.display()
        )));
    }
    let local = filename.strip_prefix("file://").unwrap_or(filename);
    if local.contains("://") {
        return Err(unresolved(
            "unsupported URI scheme (package:// and file:// are)".to_owned(),
        ));
    }
    let path = Path::new(local);
    if path.is_absolute() {
        return Ok(path.to_path_buf());
    }
    let base = base_dir.ok_or_else(|| {
        unresolved(
            "relative mesh path, but the URDF came without a folder to resolve it against"
                .to_owned(),
        )
    })?;
    Ok(base.join(path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3};

    const BRANCHED: &str = r#"<robot name="branched">
  <link name="base"/>
  <link name="a"><visual><origin xyz="0 0 0.1"/><geometry><box size="0.1 0.2 0.3"/></geometry></visual></link>
  <link name="b"/>
  <link name="c"><collision><geometry><sphere radius="0.05"/></geometry></collision></link>
  <link name="d"/>
  <joint name="j_a" type="revolute">
    <parent link="base"/><child link="a"/>
    <origin xyz="0 0 1" rpy="0 0 0"/><axis xyz="0 0 2"/>
    <limit lower="-1" upper="1" effort="5" velocity="2"/>
  </joint>
  <joint name="j_c" type="continuous">
    <parent link="a"/><child link="c"/><axis xyz="1 0 0"/>
  </joint>
  <joint name="j_b" type="prismatic">
    <parent link="a"/><child link="b"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.2" effort="5" velocity="2"/>
  </joint>
  <joint name="j_d" type="fixed">
    <parent link="b"/><child link="d"/>
  </joint>
</robot>"#;

    fn load(xml: &str) -> Result<RobotModel, GeometryError> {
        RobotModel::from_urdf_str(xml, None, &LoadOptions::default())
    }

    #[test]
    fn tree_order_names_limits_and_subtrees() {
        let model = load(BRANCHED).unwrap();
        assert_eq!(model.name(), "branched");
        assert_eq!(model.root_link_name(), "base");
        assert_eq!(model.link_names(), ["base", "a", "b", "c", "d"]);
        // j_c is listed before j_b, so it comes first among a's children.
        assert_eq!(model.movable_joint_names(), ["j_a", "j_c", "j_b"]);
        let a = model.link_index("a").unwrap();
        let names = |links: Vec<usize>| -> Vec<String> {
            links
                .iter()
                .map(|&l| model.links()[l].name.clone())
                .collect()
        };
        assert_eq!(names(model.child_links(a)), ["c", "b"]);
        assert_eq!(names(model.subtree_links(a)), ["a", "c", "b", "d"]);
        assert_eq!(names(model.subtree_links_by_name("b").unwrap()), ["b", "d"]);
        assert!(matches!(
            model.subtree_links_by_name("nope"),
            Err(GeometryError::UnknownLink(_))
        ));
        let d = model.link_index("d").unwrap();
        let above: Vec<&str> = model
            .joints_above(d)
            .iter()
            .map(|&j| model.joints()[j].name.as_str())
            .collect();
        assert_eq!(above, ["j_a", "j_b", "j_d"]);

        let limits = model.joint_limits("j_a").unwrap();
        assert_eq!(
            (limits.lower, limits.upper, limits.effort, limits.velocity),
            (-1.0, 1.0, 5.0, 2.0)
        );
        assert_eq!(model.joint_limits("j_c").unwrap().upper, f64::INFINITY);
        assert!(matches!(
            model.joint_limits("zz"),
            Err(GeometryError::UnknownJoint(_))
        ));
        assert_eq!(*model.joint("j_a").unwrap().axis, Vector3::z());

        // Visual geometry by default: a has its box, c's sphere is collision.
        assert_eq!(model.link("a").unwrap().geometry.len(), 1);
        assert!(model.link("c").unwrap().geometry.is_empty());
        let geometry = &model.link("a").unwrap().geometry[0];
        assert_eq!(
            geometry.link_from_geometry.translation.vector,
            Vector3::new(0.0, 0.0, 0.1)
        );
        let collision = RobotModel::from_urdf_str(
            BRANCHED,
            None,
            &LoadOptions {
                geometry: GeometrySource::Collision,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(collision.link("a").unwrap().geometry.is_empty());
        assert_eq!(
            collision.link("c").unwrap().geometry[0].shape,
            Shape::Sphere { radius: 0.05 }
        );
    }

    #[test]
    fn rpy_is_fixed_axis_roll_pitch_yaw() {
        let (roll, pitch, yaw) = (0.3, -0.7, 1.9);
        let pose = isometry_from_xyz_rpy([1.0, 2.0, 3.0], [roll, pitch, yaw]);
        let rx = Matrix3::new(
            1.0,
            0.0,
            0.0,
            0.0,
            roll.cos(),
            -roll.sin(),
            0.0,
            roll.sin(),
            roll.cos(),
        );
        let ry = Matrix3::new(
            pitch.cos(),
            0.0,
            pitch.sin(),
            0.0,
            1.0,
            0.0,
            -pitch.sin(),
            0.0,
            pitch.cos(),
        );
        let rz = Matrix3::new(
            yaw.cos(),
            -yaw.sin(),
            0.0,
            yaw.sin(),
            yaw.cos(),
            0.0,
            0.0,
            0.0,
            1.0,
        );
        let expected = rz * ry * rx;
        let got: Rotation3<f64> = pose.rotation.to_rotation_matrix();
        assert!((got.matrix() - expected).norm() < 1e-12);
        assert_eq!(pose.translation.vector, Vector3::new(1.0, 2.0, 3.0));
    }

    fn expect_urdf_error(xml: &str, what: &str, reason_part: &str) {
        match load(xml) {
            Err(GeometryError::Urdf { what: w, reason }) => {
                assert_eq!(w, what, "{reason}");
                assert!(reason.contains(reason_part), "{reason}");
            }
            other => panic!("expected a URDF error about {what}, got {other:?}"),
        }
    }

    #[test]
    fn broken_trees_are_errors_naming_the_culprit() {
        let link = |n: &str| format!(r#"<link name="{n}"/>"#);
        let joint = |n: &str, p: &str, c: &str| {
            format!(
                r#"<joint name="{n}" type="fixed"><parent link="{p}"/><child link="{c}"/></joint>"#
            )
        };
        let robot = |body: String| format!(r#"<robot name="r">{body}</robot>"#);

        expect_urdf_error(
            &robot(link("a") + &link("b") + &joint("j", "ghost", "b")),
            "joint \"j\"",
            "unknown parent link \"ghost\"",
        );
        expect_urdf_error(
            &robot(link("a") + &joint("j", "a", "ghost")),
            "joint \"j\"",
            "unknown child link",
        );
        expect_urdf_error(
            &robot(
                link("a")
                    + &link("b")
                    + &link("c")
                    + &joint("j1", "a", "c")
                    + &joint("j2", "b", "c"),
            ),
            "link \"c\"",
            "two parent joints",
        );
        // root → a, and b ↔ c in a loop hanging off nothing.
        expect_urdf_error(
            &robot(
                link("root")
                    + &link("a")
                    + &link("b")
                    + &link("c")
                    + &joint("j1", "root", "a")
                    + &joint("j2", "b", "c")
                    + &joint("j3", "c", "b"),
            ),
            "link \"b\"",
            "cycle",
        );
        expect_urdf_error(
            &robot(link("a") + &joint("j", "a", "a")),
            "link \"a\"",
            "cycle",
        );
        expect_urdf_error(&robot(link("a") + &link("b")), "tree", "exactly one root");
        expect_urdf_error(&robot(link("a") + &link("a")), "link \"a\"", "duplicate");
        expect_urdf_error(
            &robot(
                link("a") + &link("b") + &link("c") + &joint("j", "a", "b") + &joint("j", "a", "c"),
            ),
            "joint \"j\"",
            "duplicate",
        );
        expect_urdf_error(
            &robot(
                link("a")
                    + &link("b")
                    + r#"<joint name="f" type="floating"><parent link="a"/><child link="b"/></joint>"#,
            ),
            "joint \"f\"",
            "not supported",
        );
        expect_urdf_error(
            &robot(
                link("a")
                    + &link("b")
                    + r#"<joint name="z" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 0"/><limit lower="0" upper="1" velocity="1"/></joint>"#,
            ),
            "joint \"z\"",
            "axis is zero",
        );
        expect_urdf_error(
            &robot(
                link("a")
                    + &link("b")
                    + r#"<joint name="l" type="revolute"><parent link="a"/><child link="b"/><limit lower="1" upper="0" velocity="1"/></joint>"#,
            ),
            "joint \"l\"",
            "interval",
        );
        expect_urdf_error(
            &robot(r#"<link name="a"><visual><geometry><sphere radius="-1"/></geometry></visual></link>"#.to_owned()),
            "link \"a\"",
            "sphere",
        );
        assert!(matches!(
            load("<robot name=\"r\"></robot>"),
            Err(GeometryError::Empty { .. })
        ));
        assert!(matches!(load("<robot"), Err(GeometryError::Urdf { .. })));
    }

    #[test]
    fn mesh_paths_resolve_without_ros() {
        let dir =
            std::env::temp_dir().join(format!("cordvip-geometry-paths-{}", std::process::id()));
        let package = dir.join("my_robot_description");
        let urdf_dir = package.join("urdf");
        std::fs::create_dir_all(urdf_dir.join("meshes")).unwrap();
        std::fs::create_dir_all(package.join("meshes")).unwrap();
        let tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
        std::fs::write(package.join("meshes/part.obj"), tri).unwrap();
        std::fs::write(urdf_dir.join("meshes/local.obj"), tri).unwrap();
        let options = LoadOptions::default();
        let resolve =
            |f: &str, opts: &LoadOptions| resolve_mesh_path(f, "l", Some(&urdf_dir), opts);

        // A folder above the URDF named like the package.
        assert_eq!(
            resolve("package://my_robot_description/meshes/part.obj", &options).unwrap(),
            package.join("meshes/part.obj")
        );
        // A package named otherwise, whose path resolves beside the URDF.
        assert_eq!(
            resolve("package://other/meshes/local.obj", &options).unwrap(),
            urdf_dir.join("meshes/local.obj")
        );
        // Caller-given roots win.
        let rooted = LoadOptions {
            package_roots: vec![("other".to_owned(), dir.clone())],
            ..Default::default()
        };
        assert_eq!(
            resolve("package://other/x.obj", &rooted).unwrap(),
            dir.join("x.obj")
        );
        assert_eq!(
            resolve("meshes/local.obj", &options).unwrap(),
            urdf_dir.join("meshes/local.obj")
        );
        let absolute = package.join("meshes/part.obj");
        assert_eq!(
            resolve(&format!("file://{}", absolute.display()), &options).unwrap(),
            absolute
        );
        assert!(resolve("package://missing/part.obj", &options).is_err());
        assert!(resolve("http://example.com/part.obj", &options).is_err());
        assert!(resolve_mesh_path("meshes/local.obj", "l", None, &options).is_err());

        // The whole load, with a mesh that is missing: the error names the
        // link and the path.
        let urdf = r#"<robot name="m">
  <link name="shell"><visual><geometry><mesh filename="package://my_robot_description/meshes/part.obj" scale="2 2 2"/></geometry></visual></link>
  <link name="lost"><visual><geometry><mesh filename="meshes/gone.stl"/></geometry></visual></link>
  <joint name="j" type="fixed"><parent link="shell"/><child link="lost"/></joint>
</robot>"#;
        let urdf_path = urdf_dir.join("m.urdf");
        std::fs::write(&urdf_path, urdf).unwrap();
        let err = RobotModel::from_urdf_file(&urdf_path, &options).unwrap_err();
        match &err {
            GeometryError::Mesh { path, reason } => {
                assert!(path.ends_with("gone.stl"), "{err}");
                assert!(reason.contains("\"lost\""), "{err}");
            }
            other => panic!("expected a mesh error, got {other:?}"),
        }
        // Kinematics only: no file is opened, so the same URDF loads.
        let kinematic = RobotModel::from_urdf_file(
            &urdf_path,
            &LoadOptions {
                geometry: GeometrySource::None,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(kinematic.links().len(), 2);

        std::fs::write(
            &urdf_path,
            urdf.replace(
                r#"<mesh filename="meshes/gone.stl"/>"#,
                "<box size=\"1 1 1\"/>",
            ),
        )
        .unwrap();
        let model = RobotModel::from_urdf_file(&urdf_path, &options).unwrap();
        let shell = &model.link("shell").unwrap().geometry[0];
        assert!(
            (shell.shape.area() - 2.0).abs() < 1e-12,
            "scale 2 → area ×4"
        );
        assert!(matches!(
            RobotModel::from_urdf_file(&dir.join("none.urdf"), &options),
            Err(GeometryError::Io { .. })
        ));
        std::fs::remove_dir_all(&dir).ok();
    }
}
