//! Forward recursions over the tree: poses, twists and classical accelerations (MIXED,
//! docs/design.md §2). Each pass fills `Data` for one state; the frame queries read it.

use crate::data::{Data, Motion};
use crate::model::Model;
use crate::pose::Pose;

/// Fills the world pose and axis of every node for base pose `base` and joint positions `s`.
pub fn forward_kinematics(model: &Model, data: &mut Data, base: &Pose, s: &[f64]) {
    data.base = *base;
    for (k, node) in model.nodes.iter().enumerate() {
        let parent = node.parent.map_or(&data.base, |p| &data.pose[p]);
        let joint_frame = node.placement.applied_to(parent);
        data.axis[k] = node.kind.axis().in_world(&joint_frame.rot);
        data.pose[k] = node.kind.move_frame(&joint_frame, s[node.dof]);
    }
}

/// Fills every node's twist from the base twist `(ṗ_B, ω_B)` and joint velocities.
/// Needs [`forward_kinematics`] for the same state first.
pub fn forward_velocity(model: &Model, data: &mut Data, base_twist: &[f64], sdot: &[f64]) {
    data.base_velocity = Motion::from_slice(base_twist);
    for (k, node) in model.nodes.iter().enumerate() {
        let (parent_pos, parent) = match node.parent {
            Some(p) => (data.pose[p].pos, data.velocity[p]),
            None => (data.base.pos, data.base_velocity),
        };
        let lever = data.pose[k].pos - parent_pos;
        let mut v = Motion {
            lin: parent.lin + parent.ang.cross(&lever),
            ang: parent.ang,
        };
        let rate = data.axis[k] * sdot[node.dof];
        if node.kind.is_revolute() {
            v.ang += rate;
        } else {
            v.lin += rate;
        }
        data.velocity[k] = v;
    }
}

/// Fills every node's classical acceleration (`p̈` of the origin, `ω̇`) from the base's and the
/// joint accelerations. Needs [`forward_velocity`] for the same state first.
pub fn forward_acceleration(
    model: &Model,
    data: &mut Data,
    base_acceleration: &[f64],
    sdot: &[f64],
    sddot: &[f64],
) {
    data.base_acceleration = Motion::from_slice(base_acceleration);
    for (k, node) in model.nodes.iter().enumerate() {
        let (parent_pos, parent_vel, parent_acc) = match node.parent {
            Some(p) => (data.pose[p].pos, data.velocity[p], data.acceleration[p]),
            None => (data.base.pos, data.base_velocity, data.base_acceleration),
        };
        let lever = data.pose[k].pos - parent_pos;
        let lever_rate = data.velocity[k].lin - parent_vel.lin;
        let mut a = Motion {
            lin: parent_acc.lin + parent_acc.ang.cross(&lever) + parent_vel.ang.cross(&lever_rate),
            ang: parent_acc.ang,
        };
        // The axis is fixed in the parent's frame, so it turns with the parent's angular velocity.
        let axis = data.axis[k];
        let axis_rate = parent_vel.ang.cross(&axis);
        let term = axis_rate * sdot[node.dof] + axis * sddot[node.dof];
        if node.kind.is_revolute() {
            a.ang += term;
        } else {
            a.lin += term;
        }
        data.acceleration[k] = a;
    }
}

/// World pose of a link or sensor frame. Needs [`forward_kinematics`].
pub fn frame_pose(model: &Model, data: &Data, frame: usize) -> Pose {
    let f = &model.frames[frame];
    f.node
        .map_or(&data.base, |k| &data.pose[k])
        .compose(&f.offset)
}

/// MIXED twist `(ṗ_i, ω_i)` of a frame, without forming its Jacobian. Needs [`forward_velocity`].
pub fn frame_twist(model: &Model, data: &Data, frame: usize) -> Motion {
    let frame_pos = frame_pose(model, data, frame).pos;
    let f = &model.frames[frame];
    let (origin, v) = match f.node {
        Some(k) => (data.pose[k].pos, data.velocity[k]),
        None => (data.base.pos, data.base_velocity),
    };
    Motion {
        lin: v.lin + v.ang.cross(&(frame_pos - origin)),
        ang: v.ang,
    }
}

/// Classical acceleration `(p̈_i, ω̇_i) = J ν̇ + J̇ ν` of a frame. Needs [`forward_acceleration`].
pub fn frame_classical_acceleration(model: &Model, data: &Data, frame: usize) -> Motion {
    let frame_pos = frame_pose(model, data, frame).pos;
    let f = &model.frames[frame];
    let (origin, v, a) = match f.node {
        Some(k) => (data.pose[k].pos, data.velocity[k], data.acceleration[k]),
        None => (data.base.pos, data.base_velocity, data.base_acceleration),
    };
    let r = frame_pos - origin;
    Motion {
        lin: a.lin + a.ang.cross(&r) + v.ang.cross(&v.ang.cross(&r)),
        ang: a.ang,
    }
}
