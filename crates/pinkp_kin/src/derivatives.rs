//! Analytic derivatives of frame poses and twists in the joint positions and velocities, as
//! dense matrices and as vector-Jacobian products (the backward passes of the torch ops, which
//! thereby never build B x L x 6 x (6+n) arrays).

use nalgebra::{Matrix3, Vector3};

use crate::columns::{motion_column, twist_position_column};
use crate::data::{Data, Motion};
use crate::kinematics::{frame_pose, frame_twist};
use crate::model::Model;

/// `∂p/∂s` (3 x n) and `∂R/∂s` (9 x n, R flattened row-major) of a frame, row-major.
/// Needs [`crate::forward_kinematics`].
pub fn frame_pose_derivatives(
    model: &Model,
    data: &Data,
    frame: usize,
    dp: &mut [f64],
    drot: &mut [f64],
) {
    let n = model.dofs();
    let pose = frame_pose(model, data, frame);
    dp[..3 * n].fill(0.0);
    drot[..9 * n].fill(0.0);
    for k in model.support(frame) {
        let c = motion_column(model, data, k, &pose.pos);
        let dof = model.nodes[k].dof;
        let d_rot = c.ang.cross_matrix() * pose.rot;
        for i in 0..3 {
            dp[i * n + dof] = c.lin[i];
            for j in 0..3 {
                drot[(3 * i + j) * n + dof] = d_rot[(i, j)];
            }
        }
    }
}

/// `∂v/∂s` and `∂v/∂ṡ` (each 6 x n, row-major) of a frame's twist `v`.
/// Needs [`crate::forward_velocity`].
pub fn frame_twist_derivatives(
    model: &Model,
    data: &Data,
    frame: usize,
    dv_ds: &mut [f64],
    dv_dsdot: &mut [f64],
) {
    let n = model.dofs();
    let pos = frame_pose(model, data, frame).pos;
    let twist = frame_twist(model, data, frame);
    dv_ds[..6 * n].fill(0.0);
    dv_dsdot[..6 * n].fill(0.0);
    for k in model.support(frame) {
        let dof = model.nodes[k].dof;
        let by_s = twist_position_column(model, data, k, &pos, &twist);
        let by_sdot = motion_column(model, data, k, &pos);
        for i in 0..3 {
            dv_ds[i * n + dof] = by_s.lin[i];
            dv_ds[(3 + i) * n + dof] = by_s.ang[i];
            dv_dsdot[i * n + dof] = by_sdot.lin[i];
            dv_dsdot[(3 + i) * n + dof] = by_sdot.ang[i];
        }
    }
}

/// Adds `(∂p/∂s)ᵀ g_p + (∂R/∂s)ᵀ g_R` to `grad_s`, for upstream gradients on a frame's
/// position (3) and rotation (3x3, row-major). Needs [`crate::forward_kinematics`].
pub fn frame_pose_vjp(
    model: &Model,
    data: &Data,
    frame: usize,
    grad_pos: &[f64],
    grad_rot: &[f64],
    grad_s: &mut [f64],
) {
    let pose = frame_pose(model, data, frame);
    let g_p = Vector3::new(grad_pos[0], grad_pos[1], grad_pos[2]);
    let g_r = Matrix3::from_row_slice(&grad_rot[..9]);
    // <G, [w]x R> = w · Σ_c R_c × G_c over columns c.
    let rot_dual: Vector3<f64> = (0..3)
        .map(|c| pose.rot.column(c).cross(&g_r.column(c)))
        .sum();
    for k in model.support(frame) {
        let c = motion_column(model, data, k, &pose.pos);
        grad_s[model.nodes[k].dof] += c.lin.dot(&g_p) + c.ang.dot(&rot_dual);
    }
}

/// Adds `(∂v/∂s)ᵀ g` to `grad_s` and `(∂v/∂ṡ)ᵀ g` to `grad_sdot`, for an upstream gradient `g`
/// (6) on a frame's twist. Needs [`crate::forward_velocity`].
///
/// For a revolute node `k` (axis z at o, twist (ṗ_k, ω_k)) and the frame at p with twist
/// (v, w), `r = p - o`, the two columns dotted with `g = (a, b)` reduce by triple-product
/// identities to `z · (r × a + b)` and
/// `z · (a (r·ω_k) - r (ω_k·a) + v × a + w × b - ṗ_k × a - ω_k × b)`: about half the work of
/// forming the columns of [`frame_twist_derivatives`] (which the tests check this against).
pub fn frame_twist_vjp(
    model: &Model,
    data: &Data,
    frame: usize,
    grad_twist: &[f64],
    grad_s: &mut [f64],
    grad_sdot: &mut [f64],
) {
    let pos = frame_pose(model, data, frame).pos;
    let twist = frame_twist(model, data, frame);
    let g = Motion::from_slice(grad_twist);
    let per_frame = twist.lin.cross(&g.lin) + twist.ang.cross(&g.ang);
    for k in model.support(frame) {
        let dof = model.nodes[k].dof;
        let z = data.axis[k];
        let node = &data.velocity[k];
        if model.nodes[k].kind.is_revolute() {
            let r = pos - data.pose[k].pos;
            grad_sdot[dof] += z.dot(&(r.cross(&g.lin) + g.ang));
            let by_s = g.lin * r.dot(&node.ang) - r * node.ang.dot(&g.lin) + per_frame
                - node.lin.cross(&g.lin)
                - node.ang.cross(&g.ang);
            grad_s[dof] += z.dot(&by_s);
        } else {
            grad_sdot[dof] += z.dot(&g.lin);
            grad_s[dof] += node.ang.cross(&z).dot(&g.lin);
        }
    }
}
