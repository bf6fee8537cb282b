//! Per-state workspace (pinocchio's `Data`): what one evaluation of the recursions fills in. One
//! per thread is reused across states so that the batched loops never allocate.

use nalgebra::Vector3;

use crate::model::Model;
use crate::pose::Pose;

/// Kinematic state of the base or of one node, all in the world frame `I` (MIXED).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    /// Linear velocity of the frame origin.
    pub lin: Vector3<f64>,
    /// Angular velocity.
    pub ang: Vector3<f64>,
}

impl Motion {
    pub const ZERO: Motion = Motion {
        lin: Vector3::new(0.0, 0.0, 0.0),
        ang: Vector3::new(0.0, 0.0, 0.0),
    };

    pub fn from_slice(v: &[f64]) -> Motion {
        Motion {
            lin: Vector3::new(v[0], v[1], v[2]),
            ang: Vector3::new(v[3], v[4], v[5]),
        }
    }

    pub fn write(&self, out: &mut [f64]) {
        out[..3].copy_from_slice(self.lin.as_slice());
        out[3..6].copy_from_slice(self.ang.as_slice());
    }
}

#[derive(Debug, Clone)]
pub struct Data {
    pub(crate) base: Pose,
    pub(crate) base_velocity: Motion,
    pub(crate) base_acceleration: Motion,
    /// World pose of each node's moving frame.
    pub(crate) pose: Vec<Pose>,
    /// World direction of each node's joint axis.
    pub(crate) axis: Vec<Vector3<f64>>,
    /// Twist of each node's frame (MIXED).
    pub(crate) velocity: Vec<Motion>,
    /// Classical acceleration of each node's frame origin and angular acceleration.
    pub(crate) acceleration: Vec<Motion>,
}

impl Data {
    pub fn new(model: &Model) -> Data {
        let n = model.nodes.len();
        Data {
            base: Pose::IDENTITY,
            base_velocity: Motion::ZERO,
            base_acceleration: Motion::ZERO,
            pose: vec![Pose::IDENTITY; n],
            axis: vec![Vector3::zeros(); n],
            velocity: vec![Motion::ZERO; n],
            acceleration: vec![Motion::ZERO; n],
        }
    }
}
