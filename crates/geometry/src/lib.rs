//! Geometry for CordViP's interaction-aware point clouds.
//!
//! - [`robot_description`]: URDF loading (the project's own UR5 + LEAP Hand,
//!   or a third-party URDF with OBJ/STL/PLY meshes) into a kinematic tree.
//! - [`mesh`] and [`surface_sampling`]: triangle meshes and primitives, and
//!   area-weighted samples on their surfaces.
//! - [`forward_kinematics`]: link poses in the base frame for a joint vector.
//! - [`hand_cloud`]: the paper's F_pc, the hand cloud in `fps` or `fixed`
//!   mode.
//! - [`object_cloud`]: object model clouds placed by tracked poses.
//! - [`farthest_point_sampling`], [`normals`], [`contact_map`],
//!   [`scene_cloud`]: the kernels the clouds and contact maps are made of.
//! - [`point_to_plane_icp`]: robust refinement of an object pose against
//!   depth points, the pose tracker's kernel.
//!
//! Rule: no async, no RPC, no neural nets here; the services wrap this
//! crate. Lengths are metres, angles radians, transforms `parent_from_child`.

pub mod contact_map;
pub mod error;
pub mod farthest_point_sampling;
pub mod forward_kinematics;
pub mod hand_cloud;
pub mod hand_surface;
pub mod mesh;
pub mod normals;
pub mod object_cloud;
pub mod point_to_plane_icp;
pub mod robot_description;
pub mod scene_cloud;
pub mod surface_sampling;

pub use error::GeometryError;

/// A point (or normal) of a cloud, metres, float32 as on the wire.
pub type Point = [f32; 3];
