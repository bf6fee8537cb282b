//! Per-(frame, node) building blocks shared by the Jacobian, the derivative matrices and the
//! vector-Jacobian products, so that each formula is written once.

use nalgebra::Vector3;

use crate::data::{Data, Motion};
use crate::model::Model;

/// Column of the MIXED Jacobian for node `k` at the point `point`: `(∂ṗ/∂ṡ_k, ∂ω/∂ṡ_k)`.
/// It is also the positional derivative `∂p/∂s_k`, and `∂R/∂s_k = [ang]x R`.
#[inline]
pub(crate) fn motion_column(model: &Model, data: &Data, k: usize, point: &Vector3<f64>) -> Motion {
    let z = data.axis[k];
    if model.nodes[k].kind.is_revolute() {
        Motion {
            lin: z.cross(&(point - data.pose[k].pos)),
            ang: z,
        }
    } else {
        Motion {
            lin: z,
            ang: Vector3::zeros(),
        }
    }
}

/// Derivative of a frame's twist in the joint position `s_k`, at fixed `ν`.
///
/// Moving `s_k` rigidly turns (or shifts) everything carried by node `k`. The part of the twist
/// produced by joints below `k` turns with it (`z × ·`); the part produced by `k` and the joints
/// above it is fixed in direction but sees the frame's point move (`ω_k × ∂p`).
#[inline]
pub(crate) fn twist_position_column(
    model: &Model,
    data: &Data,
    k: usize,
    point: &Vector3<f64>,
    twist: &Motion,
) -> Motion {
    let z = data.axis[k];
    let node = &data.velocity[k];
    if model.nodes[k].kind.is_revolute() {
        let r = point - data.pose[k].pos;
        let carried_by_k = node.lin + node.ang.cross(&r);
        Motion {
            lin: node.ang.cross(&z.cross(&r)) + z.cross(&(twist.lin - carried_by_k)),
            ang: z.cross(&(twist.ang - node.ang)),
        }
    } else {
        Motion {
            lin: node.ang.cross(&z),
            ang: Vector3::zeros(),
        }
    }
}
