//! pinkp_kin: kinematics of URDF (human) models for PINKP.
//!
//! A [`Model`] is built once from a URDF and a joint selection; a [`Data`] workspace holds one
//! state's recursions. Per-state algorithms are named for what they compute (pinocchio style):
//! [`forward_kinematics`], [`forward_velocity`], [`forward_acceleration`], then frame queries
//! ([`frame_pose`], [`frame_jacobian`], [`frame_twist`], derivatives and vector-Jacobian
//! products). The [`batch`] module evaluates them over many states in parallel; [`ik`] solves
//! multi-target inverse kinematics (batched in [`ik::inverse_kinematics_batch`]);
//! [`refine`] refines predicted states against measured link twists (a cone program, Clarabel).
//!
//! Conventions (docs/design.md §2): world z up, floating base at the URDF root, MIXED velocities
//! `v_i = (ṗ_i, ω_i)` in the world frame, Jacobians 6 x (6 + n) with rows `[linear; angular]` and
//! columns `[base linear, base angular, joints]`.

pub mod batch;
mod columns;
mod data;
mod derivatives;
mod error;
pub mod ik;
mod jacobian;
mod joint;
mod kinematics;
mod model;
pub mod network;
mod pose;
#[cfg(feature = "python")]
mod python;
pub mod refine;
pub mod stream;
mod urdf;

pub use data::{Data, Motion};
pub use derivatives::{
    frame_pose_derivatives, frame_pose_vjp, frame_twist_derivatives, frame_twist_vjp,
};
pub use error::{KinError, Result, TextPos};
pub use jacobian::frame_jacobian;
pub use joint::{Axis, JointKind};
pub use kinematics::{
    forward_acceleration, forward_kinematics, forward_velocity, frame_classical_acceleration,
    frame_pose, frame_twist,
};
pub use model::Model;
pub use pose::Pose;
pub use urdf::Sensor;
