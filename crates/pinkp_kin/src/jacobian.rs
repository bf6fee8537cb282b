//! MIXED frame Jacobians, 6 x (6 + n), rows `[linear; angular]`, columns
//! `[base linear, base angular, joints in the model's order]` (docs/design.md §2).

use crate::columns::motion_column;
use crate::data::Data;
use crate::kinematics::frame_pose;
use crate::model::Model;

/// Writes the Jacobian of a frame into `out` (row-major, 6 x (6 + n)).
/// Needs [`crate::forward_kinematics`].
pub fn frame_jacobian(model: &Model, data: &Data, frame: usize, out: &mut [f64]) {
    let cols = 6 + model.dofs();
    let frame_pos = &frame_pose(model, data, frame).pos;
    out[..6 * cols].fill(0.0);
    let r = frame_pos - data.base.pos;
    for i in 0..3 {
        out[i * cols + i] = 1.0;
        out[(3 + i) * cols + 3 + i] = 1.0;
    }
    // ṗ_i gains ω_B × r = -[r]x ω_B.
    let minus_skew = [[0.0, r.z, -r.y], [-r.z, 0.0, r.x], [r.y, -r.x, 0.0]];
    for (i, row) in minus_skew.iter().enumerate() {
        out[i * cols + 3..i * cols + 6].copy_from_slice(row);
    }
    for k in model.support(frame) {
        let c = motion_column(model, data, k, frame_pos);
        let col = 6 + model.nodes[k].dof;
        for i in 0..3 {
            out[i * cols + col] = c.lin[i];
            out[(3 + i) * cols + col] = c.ang[i];
        }
    }
}
