//! Batched evaluation over N states, parallel with rayon. Inputs are flat row-major arrays
//! (`base_pose` N x 16, `s` N x n, twists N x 6, ...); outputs likewise, state-major.
//!
//! One driver, [`run_models`], validates the inputs, runs the recursions each query needs and
//! hands each state's slots of the output arrays to the query, which writes them in place (into
//! the caller's arrays, or new ones from [`collect`]); every function below is a query on top.

use std::ops::Range;

use rayon::prelude::*;

use crate::data::{Data, Motion};
use crate::derivatives::{
    frame_pose_derivatives, frame_pose_vjp, frame_twist_derivatives, frame_twist_vjp,
};
use crate::error::{KinError, Result};
use crate::jacobian::frame_jacobian;
use crate::kinematics::{
    forward_acceleration, forward_kinematics, forward_velocity, frame_classical_acceleration,
    frame_pose, frame_twist,
};
use crate::model::Model;
use crate::pose::{check_homogeneous, Pose};

/// The state arrays of a batch. Queries read only the fields of their order; others may be empty.
#[derive(Debug, Clone, Copy, Default)]
pub struct Inputs<'a> {
    pub base_pose: &'a [f64],
    pub s: &'a [f64],
    pub base_twist: &'a [f64],
    pub sdot: &'a [f64],
    pub base_acceleration: &'a [f64],
    pub sddot: &'a [f64],
}

/// How far the recursions must go for a query.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Order {
    Position,
    Velocity,
    Acceleration,
}

/// States per block (one rayon task): enough to amortise its scheduling, few enough to balance.
const MIN_STATES_PER_TASK: usize = 64;

pub(crate) fn expect_len(
    name: &'static str,
    got: usize,
    expected: usize,
    detail: impl Into<String>,
) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(KinError::Shape {
            name,
            expected,
            got,
            detail: detail.into(),
        })
    }
}

pub(crate) fn check_finite(name: &'static str, values: &[f64], state: usize) -> Result<()> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(KinError::NonFinite { name, state })
    }
}

pub(crate) fn check_frames(model: &Model, frames: &[usize]) -> Result<()> {
    match frames.iter().find(|&&f| f >= model.frames.len()) {
        Some(f) => Err(KinError::UnknownFrame {
            name: format!("#{f}"),
        }),
        None => Ok(()),
    }
}

/// The number of states of a batch, after checking every array the order needs.
fn batch_size(model: &Model, inputs: &Inputs<'_>, order: Order) -> Result<usize> {
    let bp = inputs.base_pose.len();
    if !bp.is_multiple_of(16) {
        return Err(KinError::Shape {
            name: "base_pose",
            expected: bp.div_ceil(16) * 16,
            got: bp,
            detail: "a multiple of 16: N row-major 4x4 matrices".into(),
        });
    }
    let (count, n) = (bp / 16, model.dofs());
    let per_state = |what: &str, width: usize| format!("{count} states x {width} {what}");
    expect_len("s", inputs.s.len(), count * n, per_state("joints", n))?;
    if order >= Order::Velocity {
        let (bt, sd) = (inputs.base_twist.len(), inputs.sdot.len());
        expect_len(
            "base_twist",
            bt,
            count * 6,
            per_state("twist components", 6),
        )?;
        expect_len("sdot", sd, count * n, per_state("joints", n))?;
    }
    if order >= Order::Acceleration {
        let (ba, sdd) = (inputs.base_acceleration.len(), inputs.sddot.len());
        expect_len(
            "base_acceleration",
            ba,
            count * 6,
            per_state("components", 6),
        )?;
        expect_len("sddot", sdd, count * n, per_state("joints", n))?;
    }
    Ok(count)
}

/// Validates state `i` and runs the recursions of `order` for it.
fn evaluate(
    model: &Model,
    data: &mut Data,
    inputs: &Inputs<'_>,
    order: Order,
    i: usize,
) -> Result<()> {
    let n = model.dofs();
    let bp = &inputs.base_pose[16 * i..16 * (i + 1)];
    check_finite("base_pose", bp, i)?;
    check_homogeneous(bp).map_err(|reason| KinError::InvalidBasePose { state: i, reason })?;
    let s = &inputs.s[i * n..(i + 1) * n];
    check_finite("s", s, i)?;
    forward_kinematics(model, data, &Pose::from_homogeneous(bp), s);
    if order >= Order::Velocity {
        let bt = &inputs.base_twist[6 * i..6 * (i + 1)];
        let sdot = &inputs.sdot[i * n..(i + 1) * n];
        check_finite("base_twist", bt, i)?;
        check_finite("sdot", sdot, i)?;
        forward_velocity(model, data, bt, sdot);
        if order >= Order::Acceleration {
            let ba = &inputs.base_acceleration[6 * i..6 * (i + 1)];
            let sddot = &inputs.sddot[i * n..(i + 1) * n];
            check_finite("base_acceleration", ba, i)?;
            check_finite("sddot", sddot, i)?;
            forward_acceleration(model, data, ba, sdot, sddot);
        }
    }
    Ok(())
}

/// The models that evaluate a batch: one for every state, or one per state (e.g. each
/// subject's own model in a training batch). All must have the same degrees of freedom.
#[derive(Debug, Clone, Copy)]
pub struct Models<'a> {
    pub models: &'a [&'a Model],
    /// Index into `models` for each state; `None` when there is a single model.
    pub of_state: Option<&'a [usize]>,
}

impl<'a> Models<'a> {
    /// One model for every state (`model` is a reference to the caller's `&Model`, so that
    /// the set can borrow a one-element slice of it).
    pub(crate) fn one(model: &'a &'a Model) -> Models<'a> {
        Models {
            models: std::slice::from_ref(model),
            of_state: None,
        }
    }

    fn check(&self, count: usize) -> Result<()> {
        let n = self.models[0].dofs();
        if let Some(m) = self.models.iter().find(|m| m.dofs() != n) {
            return Err(KinError::Shape {
                name: "models",
                expected: n,
                got: m.dofs(),
                detail: "every model of a batch must have the same degrees of freedom".into(),
            });
        }
        match self.of_state {
            None if self.models.len() == 1 => Ok(()),
            None => Err(KinError::Shape {
                name: "model_of_state",
                expected: count,
                got: 0,
                detail: "a model index per state is needed with several models".into(),
            }),
            Some(index) => {
                expect_len(
                    "model_of_state",
                    index.len(),
                    count,
                    format!("{count} states"),
                )?;
                match index.iter().find(|&&m| m >= self.models.len()) {
                    Some(&m) => Err(KinError::Shape {
                        name: "model_of_state",
                        expected: self.models.len(),
                        got: m,
                        detail: "model indices must be below the number of models".into(),
                    }),
                    None => Ok(()),
                }
            }
        }
    }

    fn of(&self, state: usize) -> usize {
        self.of_state.map_or(0, |index| index[state])
    }
}

/// Splits the first `states` records (`widths[k]` numbers each) off each of `arrays`.
fn take_front<'a, const N: usize>(
    arrays: &mut [&'a mut [f64]; N],
    widths: [usize; N],
    states: usize,
) -> [&'a mut [f64]; N] {
    std::array::from_fn(|k| {
        let (front, back) = std::mem::take(&mut arrays[k]).split_at_mut(widths[k] * states);
        arrays[k] = back;
        front
    })
}

/// Evaluates every state of the batch with its model and lets `query` write its records: state
/// `i` gets `widths[k]` numbers of each output array `k` (named for errors), in place. `query`
/// gets the model's index, the evaluated workspace and the state index. On an error the outputs
/// may be partly written.
///
/// States go in blocks of [`MIN_STATES_PER_TASK`], the rayon tasks, which reuse a workspace
/// per split of the work; with one rayon thread or a single block they run on the calling
/// thread with one workspace, without rayon's task overhead.
fn run_models<const N: usize, F>(
    set: Models<'_>,
    inputs: &Inputs<'_>,
    order: Order,
    outputs: [(&'static str, &mut [f64]); N],
    widths: [usize; N],
    query: F,
) -> Result<()>
where
    F: Fn(usize, &Data, usize, [&mut [f64]; N]) + Sync,
{
    let count = batch_size(set.models[0], inputs, order)?;
    set.check(count)?;
    for ((name, values), width) in outputs.iter().zip(widths) {
        let detail = format!("{count} states x {width} numbers");
        expect_len(name, values.len(), count * width, detail)?;
    }
    let mut rest = outputs.map(|(_, values)| values);
    let blocks: Vec<_> = (0..count)
        .step_by(MIN_STATES_PER_TASK)
        .map(|start| {
            let len = MIN_STATES_PER_TASK.min(count - start);
            (start..start + len, take_front(&mut rest, widths, len))
        })
        .collect();
    let workspaces = || set.models.iter().map(|m| Data::new(m)).collect::<Vec<_>>();
    let block = |data: &mut Vec<Data>, (states, mut records): (Range<usize>, [&mut [f64]; N])| {
        for i in states {
            let m = set.of(i);
            evaluate(set.models[m], &mut data[m], inputs, order, i)?;
            query(m, &data[m], i, take_front(&mut records, widths, 1));
        }
        Ok(())
    };
    if blocks.len() <= 1 || rayon::current_num_threads() == 1 {
        let mut data = workspaces();
        blocks.into_iter().try_for_each(|b| block(&mut data, b))
    } else {
        blocks.into_par_iter().try_for_each_init(workspaces, block)
    }
}

/// [`run_models`] into new zeroed arrays of `widths[k]` numbers per state.
fn collect<const N: usize, F>(
    set: Models<'_>,
    inputs: &Inputs<'_>,
    order: Order,
    widths: [usize; N],
    query: F,
) -> Result<[Vec<f64>; N]>
where
    F: Fn(usize, &Data, usize, [&mut [f64]; N]) + Sync,
{
    let count = batch_size(set.models[0], inputs, order)?;
    let mut arrays = widths.map(|w| vec![0.0; count * w]);
    let outputs = arrays.each_mut().map(|a| ("output", a.as_mut_slice()));
    run_models(set, inputs, order, outputs, widths, query)?;
    Ok(arrays)
}

/// Frame poses (N x L x 16: row-major 4x4 matrices) and MIXED frame Jacobians
/// (N x L x 6 x (6 + n)), written in place into the arrays given, from one forward kinematics
/// pass per state; `None` skips that output. On an error the arrays may be partly written.
pub fn poses_and_jacobians_into(
    model: &Model,
    frames: &[usize],
    inputs: &Inputs<'_>,
    poses: Option<&mut [f64]>,
    jacobians: Option<&mut [f64]>,
) -> Result<()> {
    check_frames(model, frames)?;
    let (l, size) = (frames.len(), 6 * (6 + model.dofs()));
    let widths = [
        poses.as_ref().map_or(0, |_| l * 16),
        jacobians.as_ref().map_or(0, |_| l * size),
    ];
    let outputs = [
        ("poses", poses.unwrap_or_default()),
        ("jacobians", jacobians.unwrap_or_default()),
    ];
    let set = Models::one(&model);
    run_models(
        set,
        inputs,
        Order::Position,
        outputs,
        widths,
        |_, data, _, [poses, jac]| {
            // A skipped output is empty: its loop does nothing.
            for (slot, &f) in poses.chunks_exact_mut(16).zip(frames) {
                frame_pose(model, data, f).write_homogeneous(slot);
            }
            for (slot, &f) in jac.chunks_exact_mut(size).zip(frames) {
                frame_jacobian(model, data, f, slot);
            }
        },
    )
}

/// Frame poses as row-major 4x4 matrices: N x L x 16.
pub fn forward_kinematics_batch(
    model: &Model,
    frames: &[usize],
    inputs: &Inputs<'_>,
) -> Result<Vec<f64>> {
    let count = batch_size(model, inputs, Order::Position)?;
    let mut poses = vec![0.0; count * frames.len() * 16];
    poses_and_jacobians_into(model, frames, inputs, Some(&mut poses), None)?;
    Ok(poses)
}

/// MIXED frame Jacobians: N x L x 6 x (6 + n).
pub fn jacobians_batch(model: &Model, frames: &[usize], inputs: &Inputs<'_>) -> Result<Vec<f64>> {
    let count = batch_size(model, inputs, Order::Position)?;
    let mut jacobians = vec![0.0; count * frames.len() * 6 * (6 + model.dofs())];
    poses_and_jacobians_into(model, frames, inputs, None, Some(&mut jacobians))?;
    Ok(jacobians)
}

/// A 6-vector per frame and state (twists, accelerations), from the recursions of `order`.
fn motions_batch(
    model: &Model,
    frames: &[usize],
    inputs: &Inputs<'_>,
    order: Order,
    motion: fn(&Model, &Data, usize) -> Motion,
) -> Result<Vec<f64>> {
    check_frames(model, frames)?;
    let set = Models::one(&model);
    let [out] = collect(
        set,
        inputs,
        order,
        [frames.len() * 6],
        |_, data, _, [out]| {
            for (slot, &f) in out.chunks_exact_mut(6).zip(frames) {
                motion(model, data, f).write(slot);
            }
        },
    )?;
    Ok(out)
}

/// MIXED frame twists `(ṗ, ω)`: N x L x 6.
pub fn twists_batch(model: &Model, frames: &[usize], inputs: &Inputs<'_>) -> Result<Vec<f64>> {
    motions_batch(model, frames, inputs, Order::Velocity, frame_twist)
}

/// Classical accelerations `(p̈, ω̇)` of the frames: N x L x 6.
pub fn classical_accelerations_batch(
    model: &Model,
    frames: &[usize],
    inputs: &Inputs<'_>,
) -> Result<Vec<f64>> {
    motions_batch(
        model,
        frames,
        inputs,
        Order::Acceleration,
        frame_classical_acceleration,
    )
}

/// `(∂p/∂s, ∂R/∂s)`: N x L x 3 x n and N x L x 9 x n.
pub fn pose_derivatives_batch(
    model: &Model,
    frames: &[usize],
    inputs: &Inputs<'_>,
) -> Result<(Vec<f64>, Vec<f64>)> {
    check_frames(model, frames)?;
    let (l, n) = (frames.len(), model.dofs());
    let set = Models::one(&model);
    let widths = [l * 3 * n, l * 9 * n];
    let [dp, drot] = collect(
        set,
        inputs,
        Order::Position,
        widths,
        |_, data, _, [dp, drot]| {
            for (j, &f) in frames.iter().enumerate() {
                let (dp, drot) = (&mut dp[j * 3 * n..], &mut drot[j * 9 * n..]);
                frame_pose_derivatives(model, data, f, dp, drot);
            }
        },
    )?;
    Ok((dp, drot))
}

/// `(∂v/∂s, ∂v/∂ṡ)` of the frame twists: each N x L x 6 x n.
pub fn twist_derivatives_batch(
    model: &Model,
    frames: &[usize],
    inputs: &Inputs<'_>,
) -> Result<(Vec<f64>, Vec<f64>)> {
    check_frames(model, frames)?;
    let block = 6 * model.dofs();
    let size = frames.len() * block;
    let set = Models::one(&model);
    let [by_s, by_sdot] = collect(
        set,
        inputs,
        Order::Velocity,
        [size, size],
        |_, data, _, [by_s, by_sdot]| {
            for (j, &f) in frames.iter().enumerate() {
                let (ds, dsdot) = (&mut by_s[j * block..], &mut by_sdot[j * block..]);
                frame_twist_derivatives(model, data, f, ds, dsdot);
            }
        },
    )?;
    Ok((by_s, by_sdot))
}

/// Gradient on `s` (N x n) of a scalar whose gradients on the frame positions (N x L x 3) and
/// rotations (N x L x 9, row-major) are given.
pub fn poses_vjp_batch(
    model: &Model,
    frames: &[usize],
    inputs: &Inputs<'_>,
    grad_pos: &[f64],
    grad_rot: &[f64],
) -> Result<Vec<f64>> {
    check_frames(model, frames)?;
    let (count, l) = (batch_size(model, inputs, Order::Position)?, frames.len());
    expect_len(
        "grad_pos",
        grad_pos.len(),
        count * l * 3,
        format!("{count} states x {l} frames x 3"),
    )?;
    expect_len(
        "grad_rot",
        grad_rot.len(),
        count * l * 9,
        format!("{count} states x {l} frames x 9"),
    )?;
    let set = Models::one(&model);
    let widths = [model.dofs()];
    let [grad_s] = collect(
        set,
        inputs,
        Order::Position,
        widths,
        |_, data, i, [grad_s]| {
            for (j, &f) in frames.iter().enumerate() {
                let (gp, gr) = (&grad_pos[(i * l + j) * 3..], &grad_rot[(i * l + j) * 9..]);
                frame_pose_vjp(model, data, f, gp, gr, grad_s);
            }
        },
    )?;
    Ok(grad_s)
}

/// Gradients on `s` and `sdot` (each N x n) of a scalar whose gradients on the frame twists
/// (N x L x 6) are given.
pub fn twists_vjp_batch(
    model: &Model,
    frames: &[usize],
    inputs: &Inputs<'_>,
    grad_twist: &[f64],
) -> Result<(Vec<f64>, Vec<f64>)> {
    check_frames(model, frames)?;
    let (count, l, n) = (
        batch_size(model, inputs, Order::Velocity)?,
        frames.len(),
        model.dofs(),
    );
    expect_len(
        "grad_twist",
        grad_twist.len(),
        count * l * 6,
        format!("{count} states x {l} frames x 6"),
    )?;
    let set = Models::one(&model);
    let [grad_s, grad_sdot] = collect(
        set,
        inputs,
        Order::Velocity,
        [n, n],
        |_, data, i, [grad_s, grad_sdot]| {
            for (j, &f) in frames.iter().enumerate() {
                let g = &grad_twist[(i * l + j) * 6..];
                frame_twist_vjp(model, data, f, g, grad_s, grad_sdot);
            }
        },
    )?;
    Ok((grad_s, grad_sdot))
}

/// Targets and per-(state, frame) weights of the physics loss.
#[derive(Debug, Clone, Copy)]
pub struct LossTargets<'a> {
    /// N x L x 3 positions, N x L x 9 rotations (row-major), N x L x 6 twists.
    pub pos: &'a [f64],
    pub rot: &'a [f64],
    pub twist: &'a [f64],
    /// N x L weights of the pose term and of the twist term (0 switches a frame off).
    pub pose_weight: &'a [f64],
    pub twist_weight: &'a [f64],
}

/// The physics loss and its gradients in one pass per state (docs/design.md §5):
/// `fk = Σ_l w_l (|p_l - p*_l|² + |R_l - R*_l|²_F)` and `dk = Σ_l u_l |v_l - v*_l|²` per state,
/// with `∂fk/∂s`, `∂dk/∂s`, `∂dk/∂ṡ`. One forward recursion serves the values and the
/// vector-Jacobian products, instead of the four passes of separate pose and twist ops.
/// Returns state-major `(fk (N), dk (N), grad_s_fk (N x n), grad_s_dk (N x n), grad_sdot_dk (N x n))`;
/// `with_twists = false` skips the twist term (and its velocity recursion).
pub fn physics_loss_batch(
    set: Models<'_>,
    frames: &[Vec<usize>],
    inputs: &Inputs<'_>,
    targets: &LossTargets<'_>,
    with_twists: bool,
) -> Result<[Vec<f64>; 5]> {
    if frames.len() != set.models.len() || set.models.is_empty() {
        return Err(KinError::Shape {
            name: "frames",
            expected: set.models.len(),
            got: frames.len(),
            detail: "one frame list per model".into(),
        });
    }
    for (model, list) in set.models.iter().zip(frames) {
        check_frames(model, list)?;
    }
    let model = set.models[0];
    let l = frames[0].len();
    if frames.iter().any(|f| f.len() != l) {
        return Err(KinError::Shape {
            name: "frames",
            expected: l,
            got: frames.iter().map(Vec::len).max().unwrap_or(0),
            detail: "the same number of frames for every model".into(),
        });
    }
    let order = if with_twists {
        Order::Velocity
    } else {
        Order::Position
    };
    let (count, n) = (batch_size(model, inputs, order)?, model.dofs());
    let per = |w: usize| format!("{count} states x {l} frames x {w}");
    expect_len("target_pos", targets.pos.len(), count * l * 3, per(3))?;
    expect_len("target_rot", targets.rot.len(), count * l * 9, per(9))?;
    expect_len("pose_weight", targets.pose_weight.len(), count * l, per(1))?;
    if with_twists {
        expect_len("target_twist", targets.twist.len(), count * l * 6, per(6))?;
        expect_len(
            "twist_weight",
            targets.twist_weight.len(),
            count * l,
            per(1),
        )?;
    }
    let widths = [1, 1, n, n, n];
    collect(set, inputs, order, widths, |m, data, i, records| {
        let (model, frames) = (set.models[m], &frames[m]);
        let [fk, dk, grad_s_fk, grad_s_dk, grad_sdot_dk] = records;
        for (j, &f) in frames.iter().enumerate() {
            let k = i * l + j;
            let w = targets.pose_weight[k];
            if w != 0.0 {
                let pose = frame_pose(model, data, f);
                let mut g_pos = [0.0; 3];
                let mut g_rot = [0.0; 9];
                for a in 0..3 {
                    let e = pose.pos[a] - targets.pos[3 * k + a];
                    fk[0] += w * e * e;
                    g_pos[a] = 2.0 * w * e;
                    for b in 0..3 {
                        let e = pose.rot[(a, b)] - targets.rot[9 * k + 3 * a + b];
                        fk[0] += w * e * e;
                        g_rot[3 * a + b] = 2.0 * w * e;
                    }
                }
                frame_pose_vjp(model, data, f, &g_pos, &g_rot, grad_s_fk);
            }
            let u = if with_twists {
                targets.twist_weight[k]
            } else {
                0.0
            };
            if u != 0.0 {
                let mut v = [0.0; 6];
                frame_twist(model, data, f).write(&mut v);
                let mut g = [0.0; 6];
                for a in 0..6 {
                    let e = v[a] - targets.twist[6 * k + a];
                    dk[0] += u * e * e;
                    g[a] = 2.0 * u * e;
                }
                frame_twist_vjp(model, data, f, &g, grad_s_dk, grad_sdot_dk);
            }
        }
    })
}
