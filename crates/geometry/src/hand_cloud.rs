//! The paper's F_pc: the hand point cloud for a joint vector, in the robot's
//! root (UR5 base) frame.
//!
//! As the authors do it: at construction every hand link gets
//! `samples_per_link` area-weighted samples on its surface, in its own frame
//! (they use 1024 per link, 17 links); per frame each link's samples move
//! with the link's forward-kinematics pose and the union is reduced to
//! `num_points` by farthest-point sampling. Unlike theirs, the samples are
//! seeded, so two processes produce the same clouds.
//!
//! [`SamplingMode::Fixed`] is the fast alternative: the FPS runs once, over
//! the union at the zero configuration, and each frame only moves the chosen
//! samples rigidly. Its points keep their identity from frame to frame; at
//! the zero configuration it returns exactly the `Fps` cloud.

use std::collections::HashMap;
use std::fmt;
use std::str::FromStr;
use std::sync::{Arc, RwLock};

use nalgebra::Isometry3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::farthest_point_sampling::farthest_point_sampling;
use crate::forward_kinematics::{JointMap, check_joint_values};
use crate::robot_description::{LinkGeometry, RobotModel};
use crate::{GeometryError, Point};

/// The hand's root link in the built-in UR5 + LEAP description.
pub const DEFAULT_HAND_ROOT_LINK: &str = "palm";
/// Surface samples per link; the authors' value (`link_num_points`).
pub const DEFAULT_SAMPLES_PER_LINK: usize = 1024;
/// Points per hand cloud; the authors' value.
pub const DEFAULT_NUM_POINTS: usize = 1024;
pub const DEFAULT_SEED: u64 = 0;
/// URDF joint driven by each entry of the project's 22-vector contract
/// (`[LEAP motor 0..15, UR5 shoulder_pan … wrist_3]`) in the built-in
/// description.
pub const BUILTIN_JOINT_LAYOUT: [&str; 22] = [
    "leap_0",
    "leap_1",
    "leap_2",
    "leap_3",
    "leap_4",
    "leap_5",
    "leap_6",
    "leap_7",
    "leap_8",
    "leap_9",
    "leap_10",
    "leap_11",
    "leap_12",
    "leap_13",
    "leap_14",
    "leap_15",
    "shoulder_pan",
    "shoulder_lift",
    "elbow",
    "wrist_1",
    "wrist_2",
    "wrist_3",
];

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HandCloudConfig {
    /// The hand is this link and every link below it.
    pub hand_root_link: String,
    pub samples_per_link: usize,
    /// The cloud size the generator prepares for at construction (the
    /// `Fixed` subset is computed then); other sizes are prepared on first use.
    pub num_points: usize,
    pub seed: u64,
    /// Entry `i` of a joint vector drives the URDF joint `joint_layout[i]`.
    pub joint_layout: Vec<String>,
}

impl Default for HandCloudConfig {
    /// The built-in robot with the authors' sizes.
    fn default() -> Self {
        Self {
            hand_root_link: DEFAULT_HAND_ROOT_LINK.to_owned(),
            samples_per_link: DEFAULT_SAMPLES_PER_LINK,
            num_points: DEFAULT_NUM_POINTS,
            seed: DEFAULT_SEED,
            joint_layout: BUILTIN_JOINT_LAYOUT.iter().map(|&s| s.to_owned()).collect(),
        }
    }
}

impl HandCloudConfig {
    /// `names` as the joint layout, or the built-in layout when `names` is
    /// empty. A layout names as many joints as the built-in one: that is
    /// the length of every joint vector on the wire.
    pub fn with_joint_names(mut self, names: &[String]) -> Result<Self, GeometryError> {
        if names.is_empty() {
            return Ok(self);
        }
        if names.len() != BUILTIN_JOINT_LAYOUT.len() {
            return Err(invalid(
                "joint names",
                format!(
                    "expected {} names, got {}",
                    BUILTIN_JOINT_LAYOUT.len(),
                    names.len()
                ),
            ));
        }
        self.joint_layout = names.to_vec();
        Ok(self)
    }
}

/// How a frame's cloud is reduced to `num_points`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SamplingMode {
    /// Farthest-point sampling of every frame's full union (the authors').
    Fps,
    /// One subset, chosen by FPS at the zero configuration, moved rigidly.
    Fixed,
}

impl SamplingMode {
    pub const ALL: [Self; 2] = [Self::Fps, Self::Fixed];

    /// The name used in configs and model manifests.
    pub fn name(self) -> &'static str {
        match self {
            Self::Fps => "fps",
            Self::Fixed => "fixed",
        }
    }
}

impl fmt::Display for SamplingMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for SamplingMode {
    type Err = GeometryError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|mode| mode.name() == s)
            .ok_or_else(|| GeometryError::InvalidParameter {
                name: "sampling mode".to_owned(),
                reason: format!("{s:?} is not one of \"fps\", \"fixed\""),
            })
    }
}

/// Samples chosen once for [`SamplingMode::Fixed`], in FPS selection order.
#[derive(Debug)]
struct FixedSubset {
    local_x: Vec<f32>,
    local_y: Vec<f32>,
    local_z: Vec<f32>,
    /// Hand-link ordinal of each sample.
    hand_link: Vec<u32>,
}

/// A rigid transform in f32, for the per-point hot loop.
#[derive(Debug, Clone, Copy)]
struct RigidF32 {
    rotation: [[f32; 3]; 3],
    translation: [f32; 3],
}

impl RigidF32 {
    fn from_isometry(pose: &Isometry3<f64>) -> Self {
        let r = pose.rotation.to_rotation_matrix();
        let m = r.matrix();
        let t = pose.translation.vector;
        let mut rotation = [[0.0f32; 3]; 3];
        for (i, row) in rotation.iter_mut().enumerate() {
            for (j, value) in row.iter_mut().enumerate() {
                *value = m[(i, j)] as f32;
            }
        }
        Self {
            rotation,
            translation: [t.x as f32, t.y as f32, t.z as f32],
        }
    }

    #[inline]
    fn apply(&self, x: f32, y: f32, z: f32) -> Point {
        let r = &self.rotation;
        let t = &self.translation;
        [
            r[0][0] * x + r[0][1] * y + r[0][2] * z + t[0],
            r[1][0] * x + r[1][1] * y + r[1][2] * z + t[1],
            r[2][0] * x + r[2][1] * y + r[2][2] * z + t[2],
        ]
    }
}

/// Makes hand clouds for one robot; cheap per frame, safe to share between
/// threads.
pub struct HandCloudGenerator {
    model: RobotModel,
    config: HandCloudConfig,
    joint_map: JointMap,
    /// Model link index of each sampled hand link (the hand subtree's links
    /// that have geometry), depth-first.
    hand_links: Vec<usize>,
    /// Link-frame samples, `samples_per_link` per hand link, link after link.
    local_x: Vec<f32>,
    local_y: Vec<f32>,
    local_z: Vec<f32>,
    fixed_subsets: RwLock<HashMap<usize, Arc<FixedSubset>>>,
}

impl fmt::Debug for HandCloudGenerator {
    // The samples are tens of thousands of floats; a summary says more.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("HandCloudGenerator")
            .field("robot", &self.model.name())
            .field("hand_root_link", &self.config.hand_root_link)
            .field("hand_links", &self.hand_link_names())
            .field("samples_per_link", &self.config.samples_per_link)
            .field("seed", &self.config.seed)
            .field("joint_layout", &self.config.joint_layout)
            .finish_non_exhaustive()
    }
}

fn invalid(name: &str, reason: impl Into<String>) -> GeometryError {
    GeometryError::InvalidParameter {
        name: name.to_owned(),
        reason: reason.into(),
    }
}

impl HandCloudGenerator {
    /// Samples the hand links' surfaces and prepares the `Fixed` subset for
    /// `config.num_points`.
    ///
    /// Errors: an unknown hand root link, a layout naming an unknown, fixed
    /// or repeated joint, a joint that moves the hand but is missing from
    /// the layout, a hand without geometry, invalid sizes.
    pub fn new(model: RobotModel, config: HandCloudConfig) -> Result<Self, GeometryError> {
        if config.samples_per_link == 0 {
            return Err(invalid("samples_per_link", "must be at least 1"));
        }
        if config.joint_layout.is_empty() {
            return Err(invalid("joint_layout", "is empty"));
        }
        let joint_map = JointMap::new(&model, &config.joint_layout)?;
        let subtree = model.subtree_links_by_name(&config.hand_root_link)?;

        let mut hand_links = Vec::new();
        let capacity = subtree.len() * config.samples_per_link;
        let (mut local_x, mut local_y, mut local_z) = (
            Vec::with_capacity(capacity),
            Vec::with_capacity(capacity),
            Vec::with_capacity(capacity),
        );
        for (position, &link_index) in subtree.iter().enumerate() {
            let Some(link) = model.links().get(link_index) else {
                continue;
            };
            if link.geometry.is_empty() {
                continue;
            }
            // One stream per subtree position: a link's samples depend only
            // on the seed and where the link sits in the hand.
            let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
            rng.set_stream(position as u64);
            let samples = sample_link(&link.geometry, config.samples_per_link, &mut rng).map_err(
                |e| match e {
                    GeometryError::InvalidParameter { name, reason } => {
                        invalid(&format!("link {:?} {name}", link.name), reason)
                    }
                    other => other,
                },
            )?;
            for p in samples {
                local_x.push(p[0]);
                local_y.push(p[1]);
                local_z.push(p[2]);
            }
            hand_links.push(link_index);
        }
        if hand_links.is_empty() {
            return Err(GeometryError::Empty {
                what: format!(
                    "geometry of the hand below link {:?}",
                    config.hand_root_link
                ),
            });
        }
        for &link in &hand_links {
            for joint in model.joints_above(link) {
                let Some(j) = model.joints().get(joint) else {
                    continue;
                };
                if j.kind.is_movable() && joint_map.slot_of_joint(joint).is_none() {
                    return Err(invalid(
                        "joint_layout",
                        format!(
                            "joint {:?} moves hand links but is not in the layout",
                            j.name
                        ),
                    ));
                }
            }
        }

        let generator = Self {
            model,
            config,
            joint_map,
            hand_links,
            local_x,
            local_y,
            local_z,
            fixed_subsets: RwLock::new(HashMap::new()),
        };
        generator.fixed_subset(generator.config.num_points)?;
        Ok(generator)
    }

    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    pub fn config(&self) -> &HandCloudConfig {
        &self.config
    }

    /// Names of the links that contribute samples, in the order of the
    /// link indices [`HandCloudGenerator::cloud_with_links`] returns.
    pub fn hand_link_names(&self) -> Vec<&str> {
        self.hand_links
            .iter()
            .filter_map(|&l| self.model.links().get(l))
            .map(|l| l.name.as_str())
            .collect()
    }

    /// Model link index of each contributing link.
    pub fn hand_links(&self) -> &[usize] {
        &self.hand_links
    }

    pub fn joint_layout(&self) -> &[String] {
        &self.config.joint_layout
    }

    /// The hand's root link.
    pub fn root_link_name(&self) -> &str {
        &self.config.hand_root_link
    }

    pub fn samples_per_link(&self) -> usize {
        self.config.samples_per_link
    }

    pub fn seed(&self) -> u64 {
        self.config.seed
    }

    /// The hand root link's pose in the robot's root frame at `joints`
    /// (layout order): the frame an object held in the hand moves with.
    pub fn root_in_base(&self, joints: &[f64]) -> Result<Isometry3<f64>, GeometryError> {
        check_joint_values(joints, self.joint_map.len(), "joint vector")?;
        let root = self
            .model
            .link_index(&self.config.hand_root_link)
            .ok_or_else(|| invalid("hand_root_link", "is not a link of the model"))?;
        let poses = self.model.forward_kinematics(&self.joint_map, joints)?;
        Ok(poses.get(root).copied().unwrap_or_else(Isometry3::identity))
    }

    /// Size of the union that `Fps` reduces: links × samples per link.
    pub fn total_samples(&self) -> usize {
        self.local_x.len()
    }

    /// The hand cloud for one joint vector (layout order), `num_points`
    /// points in the root frame, metres.
    pub fn cloud(
        &self,
        joints: &[f64],
        mode: SamplingMode,
        num_points: usize,
    ) -> Result<Vec<Point>, GeometryError> {
        let mut points = Vec::with_capacity(num_points);
        self.cloud_into(joints, mode, num_points, &mut points)?;
        Ok(points)
    }

    /// [`HandCloudGenerator::cloud`] into a caller-owned buffer (cleared first).
    pub fn cloud_into(
        &self,
        joints: &[f64],
        mode: SamplingMode,
        num_points: usize,
        points: &mut Vec<Point>,
    ) -> Result<(), GeometryError> {
        points.clear();
        self.cloud_impl(joints, mode, num_points, points, None)
    }

    /// The cloud and, for each point, the index into
    /// [`HandCloudGenerator::hand_link_names`] of the link it lies on (the
    /// authors' fourth column).
    pub fn cloud_with_links(
        &self,
        joints: &[f64],
        mode: SamplingMode,
        num_points: usize,
    ) -> Result<(Vec<Point>, Vec<u32>), GeometryError> {
        let mut points = Vec::with_capacity(num_points);
        let mut links = Vec::with_capacity(num_points);
        self.cloud_impl(joints, mode, num_points, &mut points, Some(&mut links))?;
        Ok((points, links))
    }

    /// Clouds for `T` frames: `frames` holds `T` joint vectors back to back;
    /// the result holds `T × num_points` points, frame after frame.
    pub fn cloud_batch(
        &self,
        frames: &[f64],
        mode: SamplingMode,
        num_points: usize,
    ) -> Result<Vec<Point>, GeometryError> {
        let width = self.joint_map.len();
        if !frames.len().is_multiple_of(width) {
            return Err(invalid(
                "joint frames",
                format!(
                    "length {} is not a multiple of the joint vector length {width}",
                    frames.len()
                ),
            ));
        }
        let mut points = Vec::with_capacity(frames.len() / width * num_points);
        for (t, frame) in frames.chunks_exact(width).enumerate() {
            if let Some(index) = frame.iter().position(|v| !v.is_finite()) {
                return Err(GeometryError::NonFinite {
                    what: format!("joint vector of frame {t}"),
                    index,
                });
            }
            self.cloud_impl(frame, mode, num_points, &mut points, None)?;
        }
        Ok(points)
    }

    fn check_num_points(&self, num_points: usize) -> Result<(), GeometryError> {
        if num_points == 0 || num_points > self.total_samples() {
            return Err(invalid(
                "num_points",
                format!(
                    "{num_points} must be between 1 and the {} surface samples of the hand (raise samples_per_link for more)",
                    self.total_samples()
                ),
            ));
        }
        Ok(())
    }

    /// Hand-link poses as f32 transforms, in hand-link order.
    fn hand_transforms(&self, joints: &[f64]) -> Result<Vec<RigidF32>, GeometryError> {
        let poses = self.model.forward_kinematics(&self.joint_map, joints)?;
        Ok(self
            .hand_links
            .iter()
            .map(|&l| RigidF32::from_isometry(poses.get(l).unwrap_or(&Isometry3::identity())))
            .collect())
    }

    /// Every sample of every hand link at `joints`, in storage order.
    fn all_samples_posed(&self, transforms: &[RigidF32]) -> Vec<Point> {
        let per_link = self.config.samples_per_link;
        let mut points = Vec::with_capacity(self.total_samples());
        for (h, transform) in transforms.iter().enumerate() {
            let range = h * per_link..(h + 1) * per_link;
            let (Some(xs), Some(ys), Some(zs)) = (
                self.local_x.get(range.clone()),
                self.local_y.get(range.clone()),
                self.local_z.get(range),
            ) else {
                continue;
            };
            for ((&x, &y), &z) in xs.iter().zip(ys).zip(zs) {
                points.push(transform.apply(x, y, z));
            }
        }
        points
    }

    fn cloud_impl(
        &self,
        joints: &[f64],
        mode: SamplingMode,
        num_points: usize,
        points: &mut Vec<Point>,
        mut links: Option<&mut Vec<u32>>,
    ) -> Result<(), GeometryError> {
        check_joint_values(joints, self.joint_map.len(), "joint vector")?;
        self.check_num_points(num_points)?;
        match mode {
            SamplingMode::Fps => {
                let transforms = self.hand_transforms(joints)?;
                let all = self.all_samples_posed(&transforms);
                let per_link = self.config.samples_per_link;
                for index in farthest_point_sampling(&all, num_points, 0) {
                    if let Some(&p) = all.get(index) {
                        points.push(p);
                        if let Some(links) = links.as_deref_mut() {
                            links.push((index / per_link) as u32);
                        }
                    }
                }
            }
            SamplingMode::Fixed => {
                let subset = self.fixed_subset(num_points)?;
                let transforms = self.hand_transforms(joints)?;
                points.reserve(subset.hand_link.len());
                for (((&x, &y), &z), &h) in subset
                    .local_x
                    .iter()
                    .zip(&subset.local_y)
                    .zip(&subset.local_z)
                    .zip(&subset.hand_link)
                {
                    if let Some(transform) = transforms.get(h as usize) {
                        points.push(transform.apply(x, y, z));
                    }
                }
                if let Some(links) = links {
                    links.extend_from_slice(&subset.hand_link);
                }
            }
        }
        Ok(())
    }

    /// The `Fixed` subset for `num_points`, computed on first use. Two
    /// threads asking at once may both compute it; the result is the same.
    fn fixed_subset(&self, num_points: usize) -> Result<Arc<FixedSubset>, GeometryError> {
        self.check_num_points(num_points)?;
        // A poisoned lock only means another thread panicked elsewhere while
        // holding it; the map is only ever changed by one complete insert.
        if let Some(subset) = self
            .fixed_subsets
            .read()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .get(&num_points)
        {
            return Ok(Arc::clone(subset));
        }
        let zero = vec![0.0; self.joint_map.len()];
        let transforms = self.hand_transforms(&zero)?;
        let all = self.all_samples_posed(&transforms);
        let chosen = farthest_point_sampling(&all, num_points, 0);
        let per_link = self.config.samples_per_link;
        let mut subset = FixedSubset {
            local_x: Vec::with_capacity(chosen.len()),
            local_y: Vec::with_capacity(chosen.len()),
            local_z: Vec::with_capacity(chosen.len()),
            hand_link: Vec::with_capacity(chosen.len()),
        };
        for index in chosen {
            if let (Some(&x), Some(&y), Some(&z)) = (
                self.local_x.get(index),
                self.local_y.get(index),
                self.local_z.get(index),
            ) {
                subset.local_x.push(x);
                subset.local_y.push(y);
                subset.local_z.push(z);
                subset.hand_link.push((index / per_link) as u32);
            }
        }
        let subset = Arc::new(subset);
        let mut cache = self
            .fixed_subsets
            .write()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        Ok(Arc::clone(cache.entry(num_points).or_insert(subset)))
    }
}

/// How far outside a sample is probed for [`sample_link`]'s hidden-face
/// test, m: well below any part's size, well above f64 rounding at 1 m.
const HIDDEN_FACE_PROBE_M: f64 = 1e-6;

/// Rounds of candidates [`sample_link`] draws before giving up on filling a
/// link whose elements hide nearly all of each other's surfaces.
const MAX_SAMPLING_ROUNDS: usize = 64;

/// `n` samples spread by area over the outer surface of a link's geometry
/// elements, in the link frame (each element's origin applied), as f32.
///
/// A link built from several primitives (the built-in hand: boxes split
/// along shared faces) has faces inside the link; a sample whose outward
/// probe point lies inside another primitive of the link is on such a face
/// and is drawn again, so the cloud covers only what a mesh of the part
/// would show. Meshes have no inside here and neither hide nor get hidden.
fn sample_link(
    geometry: &[LinkGeometry],
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<Point>, GeometryError> {
    let areas: Vec<f64> = geometry.iter().map(|g| g.shape.area()).collect();
    let mut cumulative = Vec::with_capacity(areas.len());
    let mut running = 0.0;
    for area_m2 in &areas {
        if !area_m2.is_finite() || *area_m2 < 0.0 {
            return Err(invalid(
                "geometry",
                format!("area {area_m2} m² is not valid"),
            ));
        }
        running += area_m2;
        cumulative.push(running);
    }
    if running <= 0.0 {
        return Err(invalid("geometry", "surface has no area to sample"));
    }
    let geometry_from_link: Vec<Isometry3<f64>> = geometry
        .iter()
        .map(|g| g.link_from_geometry.inverse())
        .collect();
    let hidden = |element: usize, point_in_link: &nalgebra::Point3<f64>| {
        geometry
            .iter()
            .zip(&geometry_from_link)
            .enumerate()
            .any(|(other, (g, from_link))| {
                other != element
                    && g.shape.contains_strictly(&(from_link * point_in_link)) == Some(true)
            })
    };

    let mut samples = Vec::with_capacity(n);
    for _ in 0..MAX_SAMPLING_ROUNDS {
        let missing = n - samples.len();
        if missing == 0 {
            break;
        }
        let mut counts = vec![0usize; geometry.len()];
        for _ in 0..missing {
            let u = rand::Rng::random::<f64>(rng) * running;
            let element = cumulative
                .partition_point(|&c| c <= u)
                .min(counts.len().saturating_sub(1));
            if let Some(count) = counts.get_mut(element) {
                *count += 1;
            }
        }
        for (element, (g, &count)) in geometry.iter().zip(&counts).enumerate() {
            if count == 0 {
                continue;
            }
            let (points, normals) = g.shape.sample_surface(count, rng)?;
            for (p, normal) in points.iter().zip(&normals) {
                let in_link = g.link_from_geometry * p;
                let probe = in_link + g.link_from_geometry.rotation * normal * HIDDEN_FACE_PROBE_M;
                if samples.len() < n && !hidden(element, &probe) {
                    samples.push([in_link.x as f32, in_link.y as f32, in_link.z as f32]);
                }
            }
        }
    }
    if samples.len() < n {
        return Err(invalid(
            "geometry",
            format!(
                "only {} of {n} samples found on the outer surface; the elements hide almost all of each other",
                samples.len()
            ),
        ));
    }
    Ok(samples)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot_description::LoadOptions;

    /// A two-finger toy hand on a one-joint arm, primitives only.
    const TOY: &str = r#"<robot name="toy">
  <link name="base"/>
  <link name="forearm"><visual><geometry><cylinder radius="0.03" length="0.3"/></geometry></visual></link>
  <link name="palm"><visual><origin xyz="0 0 0.02"/><geometry><box size="0.08 0.1 0.02"/></geometry></visual></link>
  <link name="f1"><visual><origin xyz="0 0 0.03"/><geometry><capsule radius="0.01" length="0.04"/></geometry></visual></link>
  <link name="f2"><visual><origin xyz="0 0 0.03" rpy="0.3 0 0"/><geometry><cylinder radius="0.01" length="0.05"/></geometry></visual>
    <visual><origin xyz="0 0 0.06"/><geometry><sphere radius="0.012"/></geometry></visual></link>
  <link name="marker"/>
  <joint name="arm" type="revolute"><parent link="base"/><child link="forearm"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" velocity="1"/></joint>
  <joint name="wrist" type="fixed"><parent link="forearm"/><child link="palm"/><origin xyz="0 0 0.3" rpy="0 0.5 0"/></joint>
  <joint name="k1" type="revolute"><parent link="palm"/><child link="f1"/><origin xyz="0.03 0.03 0.03"/><axis xyz="1 0 0"/>
    <limit lower="-2" upper="2" velocity="1"/></joint>
  <joint name="k2" type="revolute"><parent link="palm"/><child link="f2"/><origin xyz="0.03 -0.03 0.03"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" velocity="1"/></joint>
  <joint name="m" type="fixed"><parent link="f2"/><child link="marker"/></joint>
</robot>"#;

    fn toy_config(samples_per_link: usize, num_points: usize, seed: u64) -> HandCloudConfig {
        HandCloudConfig {
            hand_root_link: "palm".to_owned(),
            samples_per_link,
            num_points,
            seed,
            joint_layout: vec!["k1".to_owned(), "k2".to_owned(), "arm".to_owned()],
        }
    }

    fn toy(samples_per_link: usize, num_points: usize, seed: u64) -> HandCloudGenerator {
        let model = RobotModel::from_urdf_str(TOY, None, &LoadOptions::default()).unwrap();
        HandCloudGenerator::new(model, toy_config(samples_per_link, num_points, seed)).unwrap()
    }

    #[test]
    fn links_without_geometry_contribute_nothing() {
        let generator = toy(64, 32, 0);
        assert_eq!(generator.hand_link_names(), ["palm", "f1", "f2"]);
        assert_eq!(generator.total_samples(), 3 * 64);
        assert_eq!(generator.root_link_name(), "palm");
        assert_eq!(generator.samples_per_link(), 64);
        assert_eq!(generator.seed(), 0);
        assert_eq!(generator.joint_layout(), ["k1", "k2", "arm"]);
    }

    #[test]
    fn fixed_equals_fps_at_zero_and_follows_the_links_elsewhere() {
        let generator = toy(200, 100, 3);
        let zero = [0.0; 3];
        let fps = generator.cloud(&zero, SamplingMode::Fps, 100).unwrap();
        let fixed = generator.cloud(&zero, SamplingMode::Fixed, 100).unwrap();
        assert_eq!(fps, fixed);

        // Moving only the arm moves the whole cloud rigidly about z.
        let turned = generator
            .cloud(&[0.0, 0.0, 0.7], SamplingMode::Fixed, 100)
            .unwrap();
        let (c, s) = (0.7f32.cos(), 0.7f32.sin());
        for (a, b) in fixed.iter().zip(&turned) {
            let expected = [c * a[0] - s * a[1], s * a[0] + c * a[1], a[2]];
            for k in 0..3 {
                assert!((expected[k] - b[k]).abs() < 1e-6);
            }
        }
        let (_, links) = generator
            .cloud_with_links(&zero, SamplingMode::Fixed, 100)
            .unwrap();
        assert_eq!(links.len(), 100);
        assert!(links.iter().all(|&l| l < 3));
        for l in 0..3 {
            assert!(links.contains(&l), "every link is represented");
        }
    }

    #[test]
    fn batch_is_frames_back_to_back() {
        let generator = toy(100, 50, 1);
        let frames = [0.1, 0.2, 0.3, -0.4, 0.5, -0.6];
        for mode in SamplingMode::ALL {
            let batch = generator.cloud_batch(&frames, mode, 50).unwrap();
            assert_eq!(batch.len(), 100);
            assert_eq!(
                batch[..50],
                generator.cloud(&frames[..3], mode, 50).unwrap()[..]
            );
            assert_eq!(
                batch[50..],
                generator.cloud(&frames[3..], mode, 50).unwrap()[..]
            );
        }
        assert!(
            generator
                .cloud_batch(&frames[..4], SamplingMode::Fixed, 50)
                .is_err()
        );
        let mut bad = frames;
        bad[4] = f64::NAN;
        assert!(matches!(
            generator.cloud_batch(&bad, SamplingMode::Fixed, 50),
            Err(GeometryError::NonFinite { index: 1, .. })
        ));
    }

    #[test]
    fn bad_joint_vectors_and_sizes_are_errors() {
        let generator = toy(50, 20, 0);
        for mode in SamplingMode::ALL {
            assert!(matches!(
                generator.cloud(&[0.0; 2], mode, 20),
                Err(GeometryError::JointCount {
                    expected: 3,
                    got: 2
                })
            ));
            assert!(matches!(
                generator.cloud(&[0.0, f64::NAN, 0.0], mode, 20),
                Err(GeometryError::NonFinite { index: 1, .. })
            ));
            assert!(matches!(
                generator.cloud(&[f64::NEG_INFINITY, 0.0, 0.0], mode, 20),
                Err(GeometryError::NonFinite { index: 0, .. })
            ));
            assert!(generator.cloud(&[0.0; 3], mode, 0).is_err());
            assert!(generator.cloud(&[0.0; 3], mode, 151).is_err());
            assert_eq!(generator.cloud(&[0.0; 3], mode, 150).unwrap().len(), 150);
        }
    }

    #[test]
    fn bad_configs_are_errors() {
        let model = RobotModel::from_urdf_str(TOY, None, &LoadOptions::default()).unwrap();
        let build = |config: HandCloudConfig| HandCloudGenerator::new(model.clone(), config);
        let mut missing_arm = toy_config(10, 5, 0);
        missing_arm.joint_layout.pop();
        let err = build(missing_arm).unwrap_err();
        assert!(err.to_string().contains("\"arm\""), "{err}");
        let mut unknown = toy_config(10, 5, 0);
        unknown.joint_layout.push("ghost".to_owned());
        assert!(matches!(
            build(unknown),
            Err(GeometryError::UnknownJoint(_))
        ));
        let mut no_root = toy_config(10, 5, 0);
        no_root.hand_root_link = "paw".to_owned();
        assert!(matches!(build(no_root), Err(GeometryError::UnknownLink(_))));
        let mut bare = toy_config(10, 5, 0);
        bare.hand_root_link = "marker".to_owned();
        assert!(matches!(build(bare), Err(GeometryError::Empty { .. })));
        assert!(build(toy_config(0, 5, 0)).is_err());
        assert!(build(toy_config(10, 31, 0)).is_err());
    }

    #[test]
    fn modes_parse_and_print() {
        for mode in SamplingMode::ALL {
            assert_eq!(mode.name().parse::<SamplingMode>().unwrap(), mode);
            assert_eq!(mode.to_string(), mode.name());
        }
        assert!("FPS".parse::<SamplingMode>().is_err());
    }

    #[test]
    fn generator_is_shareable_between_threads() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<HandCloudGenerator>();
        let generator = toy(100, 40, 0);
        let expected = generator
            .cloud(&[0.2, 0.1, 0.0], SamplingMode::Fixed, 30)
            .unwrap();
        std::thread::scope(|scope| {
            let handles: Vec<_> = (0..4)
                .map(|_| {
                    scope.spawn(|| {
                        generator
                            .cloud(&[0.2, 0.1, 0.0], SamplingMode::Fixed, 30)
                            .unwrap()
                    })
                })
                .collect();
            for handle in handles {
                assert_eq!(handle.join().unwrap(), expected);
            }
        });
    }
}
