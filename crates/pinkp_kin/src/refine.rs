//! Run-time refinement of a predicted state against measured link twists (DESIGN §5,
//! "Inference"), a second-order-cone program solved with Clarabel.
//!
//! Given the network's first predicted step `(s̃, ṡ̃)`, the base pose and twist, and for each
//! refinement frame `i` a measured MIXED twist `v_i` with per-component weights `M_i` (1 where
//! the component was measured, 0 where not), it solves
//!
//! `min |W_s (s - s̃)|² + |W_v (ṡ - ṡ̃)|²`
//! `s.t. |M_i (G_i(s, ṡ) - v_i)|² <= ε_i` for every frame `i`, and `lower <= s <= upper`,
//!
//! with the frame twists `G_i` linearised at a point `(s_l, ṡ_l)`: `G_i(s_l, ṡ_l) + ∂v/∂s Δs +
//! ∂v/∂ṡ Δṡ` (the twist is linear in `ṡ`, so only the `s` dependence is approximate). The first
//! linearisation is at the prediction; each of `relinearizations` further solves linearises at
//! the previous solution, which removes most of the linearisation error when the correction of
//! `s` is large.
//!
//! Joints that move none of the frames enter no constraint, so their solution is closed-form
//! (the prediction, clipped to the limits) and the cone program has only the others, the
//! *active* joints. In Clarabel's form `min ½ xᵀPx + qᵀx, Ax + z = b, z ∈ K` its unknowns are
//! the active joints' step from the linearisation point, `x = (Δs, Δṡ)`, so
//! `P = 2 diag(W_s², W_v²)`, `q = P (x_l - x̃)`, one non-negative row pair per active joint
//! with finite limits, and one cone of dimension 7 per frame,
//! `(√ε_i, M_i (G_i + ∂G_i x - v_i))`. The sparsity is fixed by the model: a twist row has
//! entries only in the columns of the frame's supporting joints, written as structural entries
//! even where a value happens to be zero, and all 6 rows of a frame exist whatever its mask.
//! So one [`clarabel::solver::DefaultSolver`] is built per [`Refiner`] (presolve,
//! zero-dropping and equilibration off: the first two would forbid in-place updates, and the
//! problem is scaled by construction, radians and radians per second with unit weights) and
//! every solve only overwrites its values (`update_P`/`update_A`/`update_q`/`update_b` from
//! buffers the refiner owns), so a step allocates nothing of its own.
//!
//! A solve that ends in a status other than `Solved` or `AlmostSolved` (e.g. infeasible: the
//! joint limits cannot reach a far-away measured twist within `ε`) leaves the prediction as it
//! was and reports the status.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use rayon::prelude::*;

use crate::batch::expect_len;
use crate::data::Data;
use crate::derivatives::frame_twist_derivatives;
use crate::error::{KinError, Result};
use crate::kinematics::{forward_kinematics, forward_velocity, frame_twist};
use crate::model::Model;
use crate::pose::{check_homogeneous, Pose};

/// Clarabel's default duality-gap and feasibility tolerance.
pub const DEFAULT_TOLERANCE: f64 = 1e-8;

/// Rows of a frame's cone: the bound `√ε` and the six twist residual components.
const CONE: usize = 7;

/// Weights, tolerances and iterations of the refinement.
#[derive(Debug, Clone, PartialEq)]
pub struct RefineOptions {
    /// `W_s`, one weight per joint (`> 0`).
    pub position_weight: Vec<f64>,
    /// `W_v`, one weight per joint (`> 0`).
    pub velocity_weight: Vec<f64>,
    /// `ε_i`, one squared-twist tolerance per refinement frame (`> 0`; (rad/s)² and (m/s)²).
    pub epsilon: Vec<f64>,
    /// Further solves, each linearised at the previous solution (0..=3).
    pub relinearizations: usize,
    /// Clarabel's duality-gap and feasibility tolerances (`> 0`; its default 1e-8).
    pub tolerance: f64,
}

impl RefineOptions {
    /// Unit weights (DESIGN §5) and one tolerance for all `frames` frames.
    pub fn uniform(dofs: usize, frames: usize, epsilon: f64) -> RefineOptions {
        RefineOptions {
            position_weight: vec![1.0; dofs],
            velocity_weight: vec![1.0; dofs],
            epsilon: vec![epsilon; frames],
            relinearizations: 0,
            tolerance: DEFAULT_TOLERANCE,
        }
    }
}

/// How a refinement ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RefineStatus {
    /// The state was replaced by the solution (Clarabel: solved or almost solved).
    Solved,
    /// The state was left as predicted because Clarabel ended with this status.
    Fallback(SolverStatus),
}

/// What one column entry of the constraint matrix `A` holds (listed in CSC order).
#[derive(Debug, Clone, Copy)]
enum Entry {
    /// `±1` of a joint limit row.
    Limit(f64),
    /// `-M ∂v/∂s` (or `∂v/∂ṡ`) of twist component `row` of frame `frame` for joint `dof`.
    Twist {
        frame: usize,
        row: usize,
        dof: usize,
        by_velocity: bool,
    },
}

/// One refinement problem's workspace and solver, for a model and a list of frames; built
/// once (per stream, or per parallel task of a batch) and reused every step.
pub struct Refiner {
    frames: Vec<usize>,
    options: RefineOptions,
    /// The joints that move at least one frame, ascending: the program's columns.
    active: Vec<usize>,
    /// `(dof, lower, upper)` of every active joint with finite limits.
    limits: Vec<(usize, f64, f64)>,
    /// The same of the other joints (clipped in closed form).
    clipped: Vec<(usize, f64, f64)>,
    entries: Vec<Entry>,
    a_values: Vec<f64>,
    p_values: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
    data: Data,
    /// Per frame: `∂v/∂s` and `∂v/∂ṡ`, each 6 x n row-major, and the twist.
    dv_ds: Vec<f64>,
    dv_dsdot: Vec<f64>,
    twist: Vec<f64>,
    s: Vec<f64>,
    sdot: Vec<f64>,
    solver: DefaultSolver<f64>,
}

fn invalid(name: &'static str, reason: impl Into<String>) -> KinError {
    KinError::InvalidValue {
        name,
        at: String::new(),
        reason: reason.into(),
    }
}

fn check_positive(name: &'static str, values: &[f64]) -> Result<()> {
    match values.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
        Some(v) => Err(invalid(name, format!("must be finite and > 0, got {v}"))),
        None => Ok(()),
    }
}

impl Refiner {
    /// A refiner for `model` with the twists of `frames` (link or sensor frame indices) as
    /// constraints.
    pub fn new(model: &Model, frames: &[usize], options: RefineOptions) -> Result<Refiner> {
        let n = model.dofs();
        if let Some(&f) = frames.iter().find(|&&f| f >= model.frames.len()) {
            return Err(KinError::UnknownFrame {
                name: format!("#{f}"),
            });
        }
        expect_len(
            "position_weight",
            options.position_weight.len(),
            n,
            "one per joint",
        )?;
        expect_len(
            "velocity_weight",
            options.velocity_weight.len(),
            n,
            "one per joint",
        )?;
        expect_len(
            "epsilon",
            options.epsilon.len(),
            frames.len(),
            "one per frame",
        )?;
        check_positive("position_weight", &options.position_weight)?;
        check_positive("velocity_weight", &options.velocity_weight)?;
        check_positive("epsilon", &options.epsilon)?;
        check_positive("tolerance", &[options.tolerance])?;
        if options.relinearizations > 3 {
            return Err(invalid(
                "relinearizations",
                format!("must be 0..=3, got {}", options.relinearizations),
            ));
        }
        // Which frames each joint moves (its column entries), from the frames' supports.
        let mut moves = vec![Vec::new(); n];
        for (i, &f) in frames.iter().enumerate() {
            for k in model.support(f) {
                moves[model.nodes[k].dof].push(i);
            }
        }
        let active: Vec<usize> = (0..n).filter(|&j| !moves[j].is_empty()).collect();
        let (limits, clipped): (Vec<_>, Vec<_>) = model
            .joint_limits()
            .iter()
            .enumerate()
            .filter(|(_, (lo, hi))| lo.is_finite() && hi.is_finite())
            .map(|(dof, &(lo, hi))| (dof, lo, hi))
            .partition(|&(dof, _, _)| !moves[dof].is_empty());
        let rows = 2 * limits.len() + CONE * frames.len();
        let mut entries = Vec::new();
        let (mut colptr, mut rowval) = (vec![0], Vec::new());
        for by_velocity in [false, true] {
            for &dof in &active {
                if !by_velocity {
                    if let Some(l) = limits.iter().position(|&(d, _, _)| d == dof) {
                        rowval.extend([2 * l, 2 * l + 1]);
                        entries.extend([Entry::Limit(1.0), Entry::Limit(-1.0)]);
                    }
                }
                // Frames are listed in order, so each joint's rows come out sorted.
                for &frame in &moves[dof] {
                    for row in 0..6 {
                        rowval.push(2 * limits.len() + CONE * frame + 1 + row);
                        entries.push(Entry::Twist {
                            frame,
                            row,
                            dof,
                            by_velocity,
                        });
                    }
                }
                colptr.push(rowval.len());
            }
        }
        let a_count = active.len();
        let a = CscMatrix::new(rows, 2 * a_count, colptr, rowval, vec![0.0; entries.len()]);
        let p_values: Vec<f64> = [&options.position_weight, &options.velocity_weight]
            .iter()
            .flat_map(|w| active.iter().map(|&j| 2.0 * w[j] * w[j]))
            .collect();
        let p = CscMatrix::new(
            2 * a_count,
            2 * a_count,
            (0..=2 * a_count).collect(),
            (0..2 * a_count).collect(),
            p_values.clone(),
        );
        let mut cones = Vec::new();
        if !limits.is_empty() {
            cones.push(SupportedConeT::NonnegativeConeT(2 * limits.len()));
        }
        cones.extend(
            frames
                .iter()
                .map(|_| SupportedConeT::SecondOrderConeT(CONE)),
        );
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .equilibrate_enable(false)
            .tol_gap_abs(options.tolerance)
            .tol_gap_rel(options.tolerance)
            .tol_feas(options.tolerance)
            .build()
            .map_err(|e| invalid("settings", e.to_string()))?;
        let q = vec![0.0; 2 * a_count];
        let mut b = vec![0.0; rows];
        for (i, &eps) in options.epsilon.iter().enumerate() {
            b[2 * limits.len() + CONE * i] = eps.sqrt();
        }
        let solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
            .map_err(|e| invalid("refinement problem", e.to_string()))?;
        let d = frames.len();
        Ok(Refiner {
            frames: frames.to_vec(),
            options,
            active,
            limits,
            clipped,
            a_values: vec![0.0; entries.len()],
            entries,
            p_values,
            q,
            b,
            data: Data::new(model),
            dv_ds: vec![0.0; d * 6 * n],
            dv_dsdot: vec![0.0; d * 6 * n],
            twist: vec![0.0; d * 6],
            s: vec![0.0; n],
            sdot: vec![0.0; n],
            solver,
        })
    }

    /// The refinement frames.
    pub fn frames(&self) -> &[usize] {
        &self.frames
    }

    /// Refines the predicted `s`, `sdot` (each n, overwritten with the solution) against the
    /// measured twists `measured` (frames x 6, MIXED) weighted per component by `mask`
    /// (frames x 6, `>= 0`: 1 measured, 0 not). `model` must be the one the refiner was built
    /// for.
    #[allow(clippy::too_many_arguments)]
    pub fn refine(
        &mut self,
        model: &Model,
        base_pose: &Pose,
        base_twist: &[f64],
        s: &mut [f64],
        sdot: &mut [f64],
        measured: &[f64],
        mask: &[f64],
    ) -> Result<RefineStatus> {
        let n = model.dofs();
        let d = self.frames.len();
        expect_len("s", s.len(), n, "one per joint")?;
        expect_len("sdot", sdot.len(), n, "one per joint")?;
        expect_len("base_twist", base_twist.len(), 6, "MIXED (v, w)")?;
        expect_len("link_velocity", measured.len(), 6 * d, "6 per frame")?;
        expect_len("mask", mask.len(), 6 * d, "6 per frame")?;
        for (name, v) in [
            ("s", &*s),
            ("sdot", &*sdot),
            ("base_twist", base_twist),
            ("link_velocity", measured),
        ] {
            if v.iter().any(|x| !x.is_finite()) {
                return Err(KinError::NonFinite { name, state: 0 });
            }
        }
        if mask.iter().any(|m| !(m.is_finite() && *m >= 0.0)) {
            return Err(invalid("mask", "must be finite and >= 0"));
        }
        self.s.copy_from_slice(s);
        self.sdot.copy_from_slice(sdot);
        for &(dof, lo, hi) in &self.clipped {
            self.s[dof] = self.s[dof].clamp(lo, hi);
        }
        for _ in 0..=self.options.relinearizations {
            self.linearize(model, base_pose, base_twist, s, sdot, measured, mask);
            let solver = &mut self.solver;
            let updated = solver
                .update_P(&self.p_values)
                .and_then(|_| solver.update_q(&self.q))
                .and_then(|_| solver.update_A(&self.a_values))
                .and_then(|_| solver.update_b(&self.b));
            updated.map_err(|e| invalid("refinement problem", e.to_string()))?;
            solver.solve();
            let status = solver.solution.status;
            if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
                return Ok(RefineStatus::Fallback(status));
            }
            let (x, a) = (&solver.solution.x, self.active.len());
            for (c, &j) in self.active.iter().enumerate() {
                self.s[j] += x[c];
                self.sdot[j] += x[a + c];
            }
        }
        s.copy_from_slice(&self.s);
        sdot.copy_from_slice(&self.sdot);
        Ok(RefineStatus::Solved)
    }

    /// Writes `q`, `A` and `b` for the linearisation at `(self.s, self.sdot)`, the objective
    /// still measured from the prediction `(s̃, ṡ̃)`.
    #[allow(clippy::too_many_arguments)]
    fn linearize(
        &mut self,
        model: &Model,
        base_pose: &Pose,
        base_twist: &[f64],
        s_pred: &[f64],
        sdot_pred: &[f64],
        measured: &[f64],
        mask: &[f64],
    ) {
        let n = model.dofs();
        forward_kinematics(model, &mut self.data, base_pose, &self.s);
        forward_velocity(model, &mut self.data, base_twist, &self.sdot);
        for (i, &f) in self.frames.iter().enumerate() {
            let block = 6 * n * i..6 * n * (i + 1);
            frame_twist_derivatives(
                model,
                &self.data,
                f,
                &mut self.dv_ds[block.clone()],
                &mut self.dv_dsdot[block],
            );
            frame_twist(model, &self.data, f).write(&mut self.twist[6 * i..6 * i + 6]);
        }
        let a = self.active.len();
        for (c, &j) in self.active.iter().enumerate() {
            self.q[c] = self.p_values[c] * (self.s[j] - s_pred[j]);
            self.q[a + c] = self.p_values[a + c] * (self.sdot[j] - sdot_pred[j]);
        }
        for (l, &(dof, lo, hi)) in self.limits.iter().enumerate() {
            self.b[2 * l] = hi - self.s[dof];
            self.b[2 * l + 1] = self.s[dof] - lo;
        }
        let offset = 2 * self.limits.len();
        for i in 0..self.frames.len() {
            for row in 0..6 {
                let c = 6 * i + row;
                self.b[offset + CONE * i + 1 + row] = mask[c] * (self.twist[c] - measured[c]);
            }
        }
        for (value, entry) in self.a_values.iter_mut().zip(&self.entries) {
            *value = match *entry {
                Entry::Limit(sign) => sign,
                Entry::Twist {
                    frame,
                    row,
                    dof,
                    by_velocity,
                } => {
                    let derivative = if by_velocity {
                        &self.dv_dsdot
                    } else {
                        &self.dv_ds
                    };
                    -mask[6 * frame + row] * derivative[6 * n * frame + row * n + dof]
                }
            };
        }
    }
}

/// The inputs of a batch of independent refinement problems (flat, row-major, state-major):
/// `base_pose` N x 16, `base_twist` N x 6, `measured` and `mask` N x frames x 6.
#[derive(Debug, Clone, Copy)]
pub struct RefineBatch<'a> {
    pub base_pose: &'a [f64],
    pub base_twist: &'a [f64],
    pub measured: &'a [f64],
    pub mask: &'a [f64],
}

/// State `i`'s row of a flat array of rows of `width` numbers.
fn at(a: &[f64], width: usize, i: usize) -> &[f64] {
    &a[width * i..width * (i + 1)]
}

/// States per rayon task: each task builds one [`Refiner`] (a Clarabel setup), so tasks must
/// hold enough solves to amortise it.
const STATES_PER_TASK: usize = 16;

/// Refines N predicted states `s`, `sdot` (each N x n, overwritten) in parallel; one status per
/// state. Inputs are validated before any state is touched.
pub fn refine_batch(
    model: &Model,
    frames: &[usize],
    options: &RefineOptions,
    batch: &RefineBatch<'_>,
    s: &mut [f64],
    sdot: &mut [f64],
) -> Result<Vec<RefineStatus>> {
    let n = model.dofs();
    let d = frames.len();
    let count = batch.base_pose.len() / 16;
    expect_len("base_pose", batch.base_pose.len(), 16 * count, "N x 4 x 4")?;
    expect_len("base_twist", batch.base_twist.len(), 6 * count, "N x 6")?;
    expect_len("s", s.len(), n * count, "N x joints")?;
    expect_len("sdot", sdot.len(), n * count, "N x joints")?;
    expect_len(
        "link_velocity",
        batch.measured.len(),
        6 * d * count,
        "N x frames x 6",
    )?;
    expect_len("mask", batch.mask.len(), 6 * d * count, "N x frames x 6")?;
    for (state, h) in batch.base_pose.chunks_exact(16).enumerate() {
        check_homogeneous(h).map_err(|reason| KinError::InvalidBasePose { state, reason })?;
    }
    // Built once here so that option errors surface before the parallel part.
    Refiner::new(model, frames, options.clone())?;
    let chunk = STATES_PER_TASK;
    s.par_chunks_mut(n * chunk)
        .zip(sdot.par_chunks_mut(n * chunk))
        .enumerate()
        .map(|(task, (s, sdot))| {
            let mut refiner = Refiner::new(model, frames, options.clone())?;
            let first = task * chunk;
            s.chunks_exact_mut(n)
                .zip(sdot.chunks_exact_mut(n))
                .enumerate()
                .map(|(k, (s, sdot))| {
                    let i = first + k;
                    let pose = Pose::from_homogeneous(at(batch.base_pose, 16, i));
                    refiner
                        .refine(
                            model,
                            &pose,
                            at(batch.base_twist, 6, i),
                            s,
                            sdot,
                            at(batch.measured, 6 * d, i),
                            at(batch.mask, 6 * d, i),
                        )
                        .map_err(|e| match e {
                            KinError::NonFinite { name, .. } => {
                                KinError::NonFinite { name, state: i }
                            }
                            other => other,
                        })
                })
                .collect::<Result<Vec<_>>>()
        })
        .collect::<Result<Vec<Vec<_>>>>()
        .map(|tasks| tasks.into_iter().flatten().collect())
}
