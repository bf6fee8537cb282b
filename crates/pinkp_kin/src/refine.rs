//! Run-time refinement of a predicted state against measured link twists (docs/design.md §5,
//! "Inference"), a second-order-cone program solved with Clarabel.
//!
//! Given the network's first predicted step `(s̃, ṡ̃)`, the base pose and twist, and for each
//! refinement frame `i` a measured MIXED twist `v_i` with per-component weights `M_i` (1 where
//! the component was measured, 0 where not), it solves
//!
//! `min |W_s (s - s̃)|² + |W_v (ṡ - ṡ̃)|² + w Σ σ_i²`
//! `s.t. |M_i (G_i(s, ṡ) - v_i)|² <= ε_i` for every frame `i`, and `lower <= s <= upper`,
//! `|m_i log(R_i(s) R̂_iᵀ)| <= √ε_R,i + σ_i`, `σ_i >= 0` for every frame with a measured
//! world rotation `R̂_i` (weight `m_i > 0`),
//!
//! with the frame twists `G_i` linearised at a point `(s_l, ṡ_l)`: `G_i(s_l, ṡ_l) + ∂v/∂s Δs +
//! ∂v/∂ṡ Δṡ` (the twist is linear in `ṡ`, so only the `s` dependence is approximate). The first
//! linearisation is at the prediction; each of `relinearizations` further solves linearises at
//! the previous solution, which removes most of the linearisation error when the correction of
//! `s` is large.
//!
//! A rotation residual is linearised as `log(R_i(s_l) R̂_iᵀ) + J_ω,i Δs`, the world angular
//! Jacobian `∂ω/∂ṡ` being the derivative of the orientation in the world frame. Its cone is
//! soft: the slack `σ_i` lets it give where the joints cannot reach the measured orientation
//! (the refined joints are a subset of the body's, the others held in a fixed posture; a
//! sensor sits askew on its segment), at the price [`ROTATION_SLACK_WEIGHT`] in the objective, so that a
//! measured orientation never makes the program infeasible. Orientations relative to the base
//! (whose own orientation comes from the pelvis sensor) pin the positions of the joints
//! between, which angular velocities alone leave free: the closed loop otherwise drifts in
//! those directions.
//!
//! Context joints: the network predicts a subset of the body's joints, and a model that held
//! the others (the spine, the shoulder girdle, the knees' ab/adduction) at a fixed posture
//! would leave the predicted joints to explain every measured orientation and angular
//! velocity, where the person moves the held joints too: on real recordings the truth state
//! itself then misses the forearms' measured orientations by 24 deg and their angular
//! velocities by 0.75 rad/s (medians; `benchmarks/refinement_residual.py`), far beyond the
//! tolerances, and the refinement pulls the shoulders and elbows away from it. So the model
//! may carry such joints as its last degrees of freedom, `RefineOptions::context_prior`: the
//! caller gives the predicted joints only, each refinement starts the context joints at
//! their prior at rest, solves them with the others under their weights, and drops their
//! solution.
//!
//! In Clarabel's form `min ½ xᵀPx + qᵀx, Ax + z = b, z ∈ K` the unknowns are steps from the
//! linearisation point, `P = 2 diag(W²)`, `q = P (x_l - x̃)`, one non-negative row per
//! limited position (below) and one second-order cone `(√ε_i, M_i (G_i + ∂G_i x - v_i))` per
//! frame.
//! What the program leaves out is what makes it small and well posed:
//!
//! - A component with weight 0 is a zero row of its cone, so only the measured components are
//!   rows. From the IMUs alone (`runtime::measure`) only the angular ones are, and each cone
//!   has dimension 4 instead of 7.
//! - A variable that enters no row is decided by the objective alone: it stays at the
//!   prediction (a position clipped to its limits) in closed form. That holds for the joints
//!   that move no frame and, per mask pattern, for the structural zeros of `∂G/∂(s, ṡ)`: a
//!   prismatic joint turns nothing, and turning a joint rotates only the axes below it, so a
//!   frame's angular velocity does not depend on the position of a joint with no revolute
//!   joint between it and the frame (the last joint of every chain). Left in, such a position
//!   would make the program degenerate whenever the prediction sits on its limit (slack and
//!   multiplier both zero at the optimum; a network trained on limit-projected IK does that
//!   often): the interior-point iterates then converge linearly, the step's error goes as the
//!   square root of the duality gap, and Clarabel stops on its numerical limits
//!   (`AlmostSolved`) before it reaches the tolerance.
//! - Frames that share no joint make independent parts of the program. A part whose cones
//!   already hold at the prediction, with its joints within their limits, is at its own
//!   optimum there (the objective's minimum is feasible), so it leaves the step's program.
//!   This is the other common degenerate case: a limb measured as predicted, with a joint on
//!   its limit.
//!
//! So the sparsity depends on the model, on which components are measured and on which parts
//! are solved, not on the values: the program of each such pattern is built once, on its
//! first use, and kept (up to 16 per [`Refiner`]; the all-components one is built with it).
//! Entries whose value happens to be zero stay structural. Each
//! [`clarabel::solver::DefaultSolver`] is built with presolve, zero-dropping and equilibration
//! off (the first two would forbid in-place updates, and the problem is scaled by
//! construction, radians and radians per second with unit weights), and every solve only
//! overwrites its values (`update_q`/`update_A`/`update_b` from buffers the program owns; `P`,
//! the weights, is fixed), so a step with a known pattern allocates nothing of its own.
//!
//! Joint-limit rows are kept in the one program rather than tried as a relaxation first: in
//! the run-time benchmark a limit is active at the optimum in over 90% of the steps, so a
//! limit-free solve would almost always be followed by the full one. But each joint has one
//! row, for the limit nearer its linearisation point (the row's sign is a value, so the
//! sparsity stays fixed): the other is at least half the joint's range away, further than any
//! correction the refinement makes. Should a solution cross it all the same, the step is
//! solved again from the prediction with both rows of every joint (a second program of the
//! same pattern). Half the limit rows took the benchmark's refinement from 67–92 to 60–70 µs
//! p50 (p99 167–213 -> 135–156) with the same solutions.
//!
//! Static regularisation is off too: every variable has a positive weight, so `P` is
//! positive definite and the KKT matrix `[P Aᵀ; A -H]` is quasi-definite, factorisable as it
//! is in any order (Clarabel's dynamic regularisation stays as the guard against a pivot lost
//! to rounding). Without the perturbation, the iterative refinement of each KKT solve is
//! needless for the angular components the IMUs give, and it took a third of the step's time:
//! over the run-time benchmark's steps, 204 -> 126 µs p50 with the same iterations and
//! solutions to 1.3e-6 of clarabel-python's. With linear components (motion capture) the
//! KKT systems of the last iterations are ill-conditioned enough that the solutions then
//! differ by up to 9e-5, so programs with a measured linear component keep it (160 µs).
//!
//! [`DEFAULT_TOLERANCE`] is tighter than Clarabel's 1e-8 because the objective is strongly
//! convex: a duality gap `δ` leaves an error of order `√δ` in the step where a constraint is
//! weakly active, about 4e-5 at 1e-8. At 1e-10, over the run-time benchmark's 1100 steps, the
//! 99th percentile of the largest difference from the exact optimum (an active-set Newton
//! polish of the KKT system) is 3e-6, and two steps with a nearly degenerate limit stay at
//! 3e-5 and 6e-5; 12.6 iterations per step against 16.7 for the full program at the same
//! tolerance (12.3 at 1e-8). Tighter still ends `AlmostSolved` more often, and less accurate.
//!
//! A solve that ends in a status other than `Solved` or `AlmostSolved` (e.g. infeasible: the
//! joint limits cannot reach a far-away measured twist within `ε`) leaves the prediction as it
//! was and reports the status.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::Matrix3;
use rayon::prelude::*;

use crate::batch::expect_len;
use crate::data::Data;
use crate::derivatives::frame_twist_derivatives;
use crate::error::{KinError, Result};
use crate::kinematics::{forward_kinematics, forward_velocity, frame_pose, frame_twist};
use crate::model::Model;
use crate::pose::{check_homogeneous, check_rotation, log_so3, Pose};

/// The duality-gap and feasibility tolerance (module docs: why not Clarabel's 1e-8).
pub const DEFAULT_TOLERANCE: f64 = 1e-10;

/// The default `ε_R` of a measured orientation: (3 deg)², the orientation error of an
/// Xsens-class IMU relative to the pelvis sensor over minutes (`pinkp.synth.imu.ImuNoise`:
/// 0.6 deg at the start, random-walking, heading three times faster), with room for the
/// sensor's misalignment on its segment.
pub const DEFAULT_ROTATION_EPSILON: f64 = 0.05235987755982988 * 0.05235987755982988;

/// `w` of a rotation cone's slack `σ` in the objective, `w σ²` (module docs): a residual
/// beyond `√ε_R` costs ten times what a joint turned by as much does, so the measured
/// orientation wins where the joints can follow it, and an orientation they cannot reach (a
/// sensor misplaced on its segment, joints the model holds fixed) bends the solution instead
/// of making the program infeasible.
pub const ROTATION_SLACK_WEIGHT: f64 = 10.0;

/// What one step's refinement frames are measured against (flat, row-major, frame-major).
#[derive(Debug, Clone, Copy)]
pub struct LinkMeasurement<'a> {
    /// MIXED twists, frames x 6.
    pub twist: &'a [f64],
    /// Weight of each twist component, frames x 6 (`>= 0`: 1 measured, 0 not).
    pub mask: &'a [f64],
    /// World rotations of the frames, frames x 9 (row-major), or empty: none measured.
    pub rotation: &'a [f64],
    /// Weight of each frame's rotation, frames (`>= 0`), or empty with `rotation`.
    pub rotation_mask: &'a [f64],
}

/// Patterns whose programs a [`Refiner`] keeps (built on first use): enough for every
/// combination of solved and closed-form parts of a few mask patterns.
const PATTERNS: usize = 16;

/// Weights, tolerances and iterations of the refinement.
#[derive(Debug, Clone, PartialEq)]
pub struct RefineOptions {
    /// `W_s`, one weight per joint (`> 0`).
    pub position_weight: Vec<f64>,
    /// `W_v`, one weight per joint (`> 0`).
    pub velocity_weight: Vec<f64>,
    /// `ε_i`, one squared-twist tolerance per refinement frame (`> 0`; (rad/s)² and (m/s)²).
    pub epsilon: Vec<f64>,
    /// `ε_R,i`, one squared-angle tolerance per refinement frame for its measured orientation
    /// (`> 0`; rad²).
    pub rotation_epsilon: Vec<f64>,
    /// Further solves, each linearised at the previous solution (0..=3).
    pub relinearizations: usize,
    /// Clarabel's duality-gap and feasibility tolerances (`> 0`; [`DEFAULT_TOLERANCE`]).
    pub tolerance: f64,
    /// The prior positions of the model's last `context_prior.len()` degrees of freedom, the
    /// context joints (module docs): empty, every degree of freedom is the caller's.
    pub context_prior: Vec<f64>,
}

impl RefineOptions {
    /// Unit weights (docs/design.md §5), one twist tolerance for all `frames` frames and
    /// [`DEFAULT_ROTATION_EPSILON`] for their orientations.
    pub fn uniform(dofs: usize, frames: usize, epsilon: f64) -> RefineOptions {
        RefineOptions {
            position_weight: vec![1.0; dofs],
            velocity_weight: vec![1.0; dofs],
            epsilon: vec![epsilon; frames],
            rotation_epsilon: vec![DEFAULT_ROTATION_EPSILON; frames],
            relinearizations: 0,
            tolerance: DEFAULT_TOLERANCE,
            context_prior: Vec::new(),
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
    /// `±1` of the row of joint limit `usize` (one-sided: the side nearer the
    /// linearisation point; two-sided, `true` is the lower limit's row).
    Limit(usize, bool),
    /// `-M ∂v/∂s` (or `∂v/∂ṡ`) of twist component `row` of frame `frame` for joint `dof`.
    Twist {
        frame: usize,
        row: usize,
        dof: usize,
        by_velocity: bool,
    },
    /// `-M_R ∂θ/∂s` of rotation axis `axis` of frame `frame` for joint `dof`: the world
    /// angular Jacobian, `∂ω/∂ṡ`.
    Rotation {
        frame: usize,
        axis: usize,
        dof: usize,
    },
    /// `-1` of a rotation cone's slack in the cone's bound row.
    Slack,
}

/// The cone program of one mask pattern (which twist components are measured) and its
/// solver, built once and updated in place.
struct Program {
    /// `6 x frames` twist components, then one rotation per frame: the component has a
    /// nonzero weight.
    pattern: Vec<bool>,
    /// The joints whose position (velocity) enters a measured component, ascending: the
    /// columns of `Δs` (then of `Δṡ`).
    positions: Vec<usize>,
    velocities: Vec<usize>,
    /// `(dof, lower, upper)` of every joint in `positions` with finite limits.
    limits: Vec<(usize, f64, f64)>,
    /// One row per limit, for the nearer limit (`sign` +1: upper, -1: lower), or two.
    two_sided: bool,
    sign: Vec<f64>,
    /// The same of the other joints (clipped in closed form).
    clipped: Vec<(usize, f64, f64)>,
    /// `(row, frame, component)` of every measured twist component (0..6) and rotation axis
    /// (6..9).
    residual_rows: Vec<(usize, usize, usize)>,
    entries: Vec<Entry>,
    a_values: Vec<f64>,
    p_values: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
    /// `None` when the program has no rows at all (nothing measured, no limits).
    solver: Option<DefaultSolver<f64>>,
}

impl Program {
    fn new(
        model: &Model,
        frames: &[usize],
        options: &RefineOptions,
        settings: &DefaultSettings<f64>,
        pattern: &[bool],
        two_sided: bool,
    ) -> Result<Program> {
        let n = model.dofs();
        let d = frames.len();
        let rotated = |i: usize| pattern[6 * d + i];
        // Per joint, the (frame, component) rows its position and its velocity enter: the
        // measured components of the frames it supports, less the structural zeros of the
        // angular rows (a prismatic joint turns nothing; turning a joint rotates only the
        // axes below it, so the angular velocity is independent of the position of a joint
        // with no revolute joint between it and the frame). A measured rotation (components
        // 6..9) depends on the position of every revolute joint that supports the frame.
        let mut by_s = vec![Vec::new(); n];
        let mut by_sdot = vec![Vec::new(); n];
        for (i, &f) in frames.iter().enumerate() {
            let mut turned_below = false;
            for k in model.support(f) {
                let node = &model.nodes[k];
                let revolute = node.kind.is_revolute();
                for c in (0..6).filter(|&c| pattern[6 * i + c]) {
                    let angular = c >= 3;
                    if !angular || (revolute && turned_below) {
                        by_s[node.dof].push((i, c));
                    }
                    if !angular || revolute {
                        by_sdot[node.dof].push((i, c));
                    }
                }
                if rotated(i) && revolute {
                    by_s[node.dof].extend((6..9).map(|c| (i, c)));
                }
                turned_below |= revolute;
            }
        }
        let positions: Vec<usize> = (0..n).filter(|&j| !by_s[j].is_empty()).collect();
        let velocities: Vec<usize> = (0..n).filter(|&j| !by_sdot[j].is_empty()).collect();
        let (limits, clipped): (Vec<_>, Vec<_>) = model
            .joint_limits()
            .iter()
            .enumerate()
            .filter(|(_, (lo, hi))| lo.is_finite() && hi.is_finite())
            .map(|(dof, &(lo, hi))| (dof, lo, hi))
            .partition(|&(dof, _, _)| !by_s[dof].is_empty());
        // Cone rows: per measured frame its twist cone (the bound `√ε`, then its measured
        // components), then its rotation cone (`√ε_R`, three axes).
        let mut residual_rows = Vec::new();
        let mut bounds = Vec::new();
        let mut slack_rows = Vec::new();
        let mut row_of = vec![usize::MAX; 9 * d];
        let sides = if two_sided { 2 } else { 1 };
        let mut rows = sides * limits.len();
        for i in 0..d {
            for (rotation, components) in [(false, 0..6), (true, 6..9)] {
                let wanted: Vec<usize> = components
                    .filter(|&c| {
                        if rotation {
                            rotated(i)
                        } else {
                            pattern[6 * i + c]
                        }
                    })
                    .collect();
                if wanted.is_empty() {
                    continue;
                }
                let first = rows;
                rows += 1;
                for c in wanted {
                    row_of[9 * i + c] = rows;
                    residual_rows.push((rows, i, c));
                    rows += 1;
                }
                let bound = if rotation {
                    options.rotation_epsilon[i]
                } else {
                    options.epsilon[i]
                };
                bounds.push((first, bound.sqrt(), rows - first));
                if rotation {
                    slack_rows.push(first);
                }
            }
        }
        let mut entries = Vec::new();
        let (mut colptr, mut rowval) = (vec![0], Vec::new());
        for (by_velocity, columns, enters) in
            [(false, &positions, &by_s), (true, &velocities, &by_sdot)]
        {
            for &dof in columns {
                if !by_velocity {
                    if let Some(l) = limits.iter().position(|&(d, _, _)| d == dof) {
                        if two_sided {
                            rowval.extend([2 * l, 2 * l + 1]);
                            entries.extend([Entry::Limit(l, false), Entry::Limit(l, true)]);
                        } else {
                            rowval.push(l);
                            entries.push(Entry::Limit(l, false));
                        }
                    }
                }
                // Frames are visited in order, so each column's rows come out sorted.
                for &(frame, row) in &enters[dof] {
                    rowval.push(row_of[9 * frame + row]);
                    entries.push(if row >= 6 {
                        Entry::Rotation {
                            frame,
                            axis: row - 6,
                            dof,
                        }
                    } else {
                        Entry::Twist {
                            frame,
                            row,
                            dof,
                            by_velocity,
                        }
                    });
                }
                colptr.push(rowval.len());
            }
        }
        // One slack per rotation cone, after the positions and velocities (module docs).
        for &row in &slack_rows {
            rowval.push(row);
            entries.push(Entry::Slack);
            colptr.push(rowval.len());
        }
        let columns = positions.len() + velocities.len() + slack_rows.len();
        let p_values: Vec<f64> = positions
            .iter()
            .map(|&j| 2.0 * options.position_weight[j].powi(2))
            .chain(
                velocities
                    .iter()
                    .map(|&j| 2.0 * options.velocity_weight[j].powi(2)),
            )
            .chain(slack_rows.iter().map(|_| 2.0 * ROTATION_SLACK_WEIGHT))
            .collect();
        let mut b = vec![0.0; rows];
        for &(row, bound, _) in &bounds {
            b[row] = bound;
        }
        let q = vec![0.0; columns];
        let solver = if rows == 0 {
            None
        } else {
            let a = CscMatrix::new(rows, columns, colptr, rowval, vec![0.0; entries.len()]);
            let p = CscMatrix::new(
                columns,
                columns,
                (0..=columns).collect(),
                (0..columns).collect(),
                p_values.clone(),
            );
            let mut cones = Vec::new();
            if !limits.is_empty() {
                cones.push(SupportedConeT::NonnegativeConeT(sides * limits.len()));
            }
            cones.extend(
                bounds
                    .iter()
                    .map(|&(_, _, dim)| SupportedConeT::SecondOrderConeT(dim)),
            );
            // Linear twist components need Clarabel's iterative refinement (module docs).
            let linear = (0..d).any(|i| pattern[6 * i..6 * i + 3].iter().any(|&m| m));
            let mut settings = settings.clone();
            settings.iterative_refinement_enable = linear;
            let solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
                .map_err(|e| invalid("refinement problem", e.to_string()))?;
            Some(solver)
        };
        Ok(Program {
            pattern: pattern.to_vec(),
            positions,
            velocities,
            sign: vec![1.0; limits.len()],
            limits,
            two_sided,
            clipped,
            residual_rows,
            a_values: vec![0.0; entries.len()],
            entries,
            p_values,
            q,
            b,
            solver,
        })
    }
}

/// Frames that share joints (transitively) and the joints that move them.
struct Component {
    frames: Vec<usize>,
    dofs: Vec<usize>,
}

/// Splits the frames into [`Component`]s.
fn components(model: &Model, frames: &[usize]) -> Vec<Component> {
    let dofs: Vec<Vec<usize>> = frames
        .iter()
        .map(|&f| model.support(f).map(|k| model.nodes[k].dof).collect())
        .collect();
    let mut group: Vec<usize> = (0..frames.len()).collect();
    for i in 0..frames.len() {
        for j in 0..i {
            if dofs[i].iter().any(|d| dofs[j].contains(d)) {
                let (from, to) = (group[i], group[j]);
                group
                    .iter_mut()
                    .filter(|g| **g == from)
                    .for_each(|g| *g = to);
            }
        }
    }
    let mut out: Vec<Component> = Vec::new();
    for i in 0..frames.len() {
        if group[i] != i {
            continue;
        }
        let members: Vec<usize> = (0..frames.len()).filter(|&j| group[j] == i).collect();
        let mut moved: Vec<usize> = members.iter().flat_map(|&j| dofs[j].clone()).collect();
        moved.sort_unstable();
        moved.dedup();
        out.push(Component {
            frames: members,
            dofs: moved,
        });
    }
    out
}

/// The refiner's buffers for one linearisation: kinematics and, per frame, `∂v/∂s` and
/// `∂v/∂ṡ` (each 6 x n row-major), the twist, the world rotation and its error from the
/// measured one (`log(R Rₘᵀ)`, world frame), and the linearisation point.
struct Workspace {
    data: Data,
    dv_ds: Vec<f64>,
    dv_dsdot: Vec<f64>,
    twist: Vec<f64>,
    rotation_error: Vec<f64>,
    s: Vec<f64>,
    sdot: Vec<f64>,
}

/// One refinement problem's workspace and solvers, for a model and a list of frames; built
/// once (per stream, or per parallel task of a batch) and reused every step.
pub struct Refiner {
    frames: Vec<usize>,
    options: RefineOptions,
    settings: DefaultSettings<f64>,
    /// The programs of the mask patterns seen so far (at most [`PATTERNS`]); `current` is
    /// the last one used.
    programs: Vec<Program>,
    current: usize,
    /// The groups of frames that share a joint, with their joints: independent parts of the
    /// program.
    components: Vec<Component>,
    /// This step's mask pattern, and the same less the components left at the prediction.
    pattern: Vec<bool>,
    reduced: Vec<bool>,
    iterations: u32,
    work: Workspace,
    /// The caller's state followed by the context joints' prior (all the model's dofs).
    full_s: Vec<f64>,
    full_sdot: Vec<f64>,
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

fn solver_settings(options: &RefineOptions) -> Result<DefaultSettings<f64>> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .equilibrate_enable(false)
        .static_regularization_enable(false)
        .tol_gap_abs(options.tolerance)
        .tol_gap_rel(options.tolerance)
        .tol_feas(options.tolerance)
        .build()
        .map_err(|e| invalid("settings", e.to_string()))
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
        expect_len(
            "rotation_epsilon",
            options.rotation_epsilon.len(),
            frames.len(),
            "one per frame",
        )?;
        check_positive("epsilon", &options.epsilon)?;
        check_positive("rotation_epsilon", &options.rotation_epsilon)?;
        check_positive("tolerance", &[options.tolerance])?;
        if options.context_prior.len() >= n {
            return Err(invalid(
                "context_prior",
                format!(
                    "has {} joints, the model {n}: the caller must keep at least one",
                    options.context_prior.len()
                ),
            ));
        }
        if let Some(v) = options.context_prior.iter().find(|v| !v.is_finite()) {
            return Err(invalid("context_prior", format!("must be finite, got {v}")));
        }
        if options.relinearizations > 3 {
            return Err(invalid(
                "relinearizations",
                format!("must be 0..=3, got {}", options.relinearizations),
            ));
        }
        let settings = solver_settings(&options)?;
        let context = !options.context_prior.is_empty();
        let d = frames.len();
        // Every component measured, built now so that the construction's errors surface here.
        let full = Program::new(
            model,
            frames,
            &options,
            &settings,
            &vec![true; 7 * d],
            false,
        )?;
        Ok(Refiner {
            frames: frames.to_vec(),
            options,
            settings,
            programs: vec![full],
            current: 0,
            components: components(model, frames),
            pattern: vec![false; 7 * d],
            reduced: vec![false; 7 * d],
            iterations: 0,
            work: Workspace {
                data: Data::new(model),
                dv_ds: vec![0.0; d * 6 * n],
                dv_dsdot: vec![0.0; d * 6 * n],
                twist: vec![0.0; d * 6],
                rotation_error: vec![0.0; d * 3],
                s: vec![0.0; n],
                sdot: vec![0.0; n],
            },
            // Only a refiner with context joints extends the caller's state.
            full_s: vec![0.0; if context { n } else { 0 }],
            full_sdot: vec![0.0; if context { n } else { 0 }],
        })
    }

    /// The refinement frames.
    pub fn frames(&self) -> &[usize] {
        &self.frames
    }

    /// Clarabel's interior-point iterations in the last [`Refiner::refine`], over its
    /// linearisations (0 when no cone program was needed).
    pub fn iterations(&self) -> u32 {
        self.iterations
    }

    /// The program of this step's mask pattern (`self.pattern`, or `self.reduced`), built on
    /// its first use.
    fn program(&mut self, model: &Model, reduced: bool, two_sided: bool) -> Result<usize> {
        let pattern = if reduced {
            &self.reduced
        } else {
            &self.pattern
        };
        let fits = |p: &Program| p.pattern == *pattern && p.two_sided == two_sided;
        if fits(&self.programs[self.current]) {
            return Ok(self.current);
        }
        let found = self.programs.iter().position(fits);
        self.current = match found {
            Some(k) => k,
            None => {
                let program = Program::new(
                    model,
                    &self.frames,
                    &self.options,
                    &self.settings,
                    pattern,
                    two_sided,
                )?;
                if self.programs.len() < PATTERNS {
                    self.programs.push(program);
                    self.programs.len() - 1
                } else {
                    // Replace the oldest pattern but the all-components one (index 0).
                    self.programs.remove(1);
                    self.programs.push(program);
                    PATTERNS - 1
                }
            }
        };
        Ok(self.current)
    }

    /// Refines the predicted `s`, `sdot` (each the model's dofs less the context joints,
    /// overwritten with the solution) against the measurement `m`: the frames' MIXED twists
    /// weighted per component, and optionally their world rotations weighted per frame (see
    /// [`LinkMeasurement`]). The context joints start at their prior, at rest, and their
    /// solution is dropped. `model` must be the one the refiner was built for.
    pub fn refine(
        &mut self,
        model: &Model,
        base_pose: &Pose,
        base_twist: &[f64],
        s: &mut [f64],
        sdot: &mut [f64],
        m: &LinkMeasurement<'_>,
    ) -> Result<RefineStatus> {
        let n = model.dofs() - self.options.context_prior.len();
        expect_len("s", s.len(), n, "one per predicted joint")?;
        expect_len("sdot", sdot.len(), n, "one per predicted joint")?;
        if n == model.dofs() {
            return self.refine_all(model, base_pose, base_twist, s, sdot, m);
        }
        let (mut full_s, mut full_sdot) = (
            std::mem::take(&mut self.full_s),
            std::mem::take(&mut self.full_sdot),
        );
        full_s[..n].copy_from_slice(s);
        full_s[n..].copy_from_slice(&self.options.context_prior);
        full_sdot[..n].copy_from_slice(sdot);
        full_sdot[n..].fill(0.0);
        let outcome = self.refine_all(model, base_pose, base_twist, &mut full_s, &mut full_sdot, m);
        if outcome.is_ok() {
            s.copy_from_slice(&full_s[..n]);
            sdot.copy_from_slice(&full_sdot[..n]);
        }
        (self.full_s, self.full_sdot) = (full_s, full_sdot);
        outcome
    }

    /// [`Refiner::refine`] of every degree of freedom of the model.
    fn refine_all(
        &mut self,
        model: &Model,
        base_pose: &Pose,
        base_twist: &[f64],
        s: &mut [f64],
        sdot: &mut [f64],
        m: &LinkMeasurement<'_>,
    ) -> Result<RefineStatus> {
        let d = self.frames.len();
        expect_len("base_twist", base_twist.len(), 6, "MIXED (v, w)")?;
        check_link_measurement(m, d)?;
        for (name, v) in [("s", &*s), ("sdot", &*sdot), ("base_twist", base_twist)] {
            if v.iter().any(|x| !x.is_finite()) {
                return Err(KinError::NonFinite { name, state: 0 });
            }
        }
        let (twist_pattern, rotation_pattern) = self.pattern.split_at_mut(6 * d);
        for (p, &w) in twist_pattern.iter_mut().zip(m.mask) {
            *p = w > 0.0;
        }
        for (i, p) in rotation_pattern.iter_mut().enumerate() {
            *p = m.rotation_mask.get(i).is_some_and(|&w| w > 0.0);
        }
        self.iterations = 0;
        let k = self.program(model, false, false)?;
        let work = &mut self.work;
        work.start_at(s, sdot, &self.programs[k].clipped);
        let mut reduced = false;
        if self.programs[k].solver.is_some() {
            work.linearize(model, &self.frames, &self.pattern, base_pose, base_twist, m);
            // A component whose cones hold at the prediction, within its limits, is at its
            // own optimum there: it leaves the program for this step.
            self.reduced.copy_from_slice(&self.pattern);
            for component in &self.components {
                let holds = component.frames.iter().all(|&i| {
                    let residual: f64 = (6 * i..6 * i + 6)
                        .map(|c| (m.mask[c] * (work.twist[c] - m.twist[c])).powi(2))
                        .sum();
                    let turned: f64 = match m.rotation_mask.get(i) {
                        Some(&w) => (3 * i..3 * i + 3)
                            .map(|c| (w * work.rotation_error[c]).powi(2))
                            .sum(),
                        None => 0.0,
                    };
                    residual <= self.options.epsilon[i]
                        && turned <= self.options.rotation_epsilon[i]
                });
                let limits = model.joint_limits();
                let inside = component.dofs.iter().all(|&j| {
                    let (lo, hi) = limits[j];
                    lo <= work.s[j] && work.s[j] <= hi
                });
                if holds && inside {
                    for &i in &component.frames {
                        self.reduced[6 * i..6 * i + 6].fill(false);
                        self.reduced[6 * d + i] = false;
                    }
                    reduced = true;
                }
            }
        }
        let k = if reduced {
            self.program(model, true, false)?
        } else {
            k
        };
        let mut outcome = self.solve(k, model, base_pose, base_twist, s, sdot, m)?;
        if outcome == Outcome::FarLimit {
            // Start again from the prediction, both limits of every joint in the program.
            let k = self.program(model, reduced, true)?;
            let (program, work) = (&self.programs[k], &mut self.work);
            work.start_at(s, sdot, &program.clipped);
            work.linearize(
                model,
                &self.frames,
                &program.pattern,
                base_pose,
                base_twist,
                m,
            );
            outcome = self.solve(k, model, base_pose, base_twist, s, sdot, m)?;
        }
        match outcome {
            Outcome::Fallback(status) => Ok(RefineStatus::Fallback(status)),
            _ => {
                s.copy_from_slice(&self.work.s);
                sdot.copy_from_slice(&self.work.sdot);
                Ok(RefineStatus::Solved)
            }
        }
    }

    /// Solves program `k` from the linearisation in the workspace (and re-linearises), the
    /// solution left in the workspace.
    #[allow(clippy::too_many_arguments)]
    fn solve(
        &mut self,
        k: usize,
        model: &Model,
        base_pose: &Pose,
        base_twist: &[f64],
        s_pred: &[f64],
        sdot_pred: &[f64],
        m: &LinkMeasurement<'_>,
    ) -> Result<Outcome> {
        let (program, work) = (&mut self.programs[k], &mut self.work);
        if program.solver.is_none() {
            return Ok(Outcome::Solved);
        }
        for linearization in 0..=self.options.relinearizations {
            if linearization > 0 {
                work.linearize(
                    model,
                    &self.frames,
                    &program.pattern,
                    base_pose,
                    base_twist,
                    m,
                );
            }
            program.update(work, s_pred, sdot_pred, m);
            let solver = program.solver.as_mut().expect("checked");
            // `P` (the weights) is the program's own and never changes.
            let updated = solver
                .update_q(&program.q)
                .and_then(|_| solver.update_A(&program.a_values))
                .and_then(|_| solver.update_b(&program.b));
            updated.map_err(|e| invalid("refinement problem", e.to_string()))?;
            solver.solve();
            self.iterations += solver.solution.iterations;
            let status = solver.solution.status;
            if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
                return Ok(Outcome::Fallback(status));
            }
            let (dx, dv) = solver.solution.x.split_at(program.positions.len());
            for (&j, step) in program.positions.iter().zip(dx) {
                work.s[j] += step;
            }
            for (&j, step) in program.velocities.iter().zip(dv) {
                work.sdot[j] += step;
            }
            if program.crosses_far_limit(&work.s) {
                return Ok(Outcome::FarLimit);
            }
        }
        Ok(Outcome::Solved)
    }
}

/// How [`Refiner::solve`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outcome {
    Solved,
    Fallback(SolverStatus),
    /// A one-sided program's solution is beyond the limit it left out.
    FarLimit,
}

impl Workspace {
    /// The linearisation point at the prediction, the `clipped` joints within their limits.
    fn start_at(&mut self, s: &[f64], sdot: &[f64], clipped: &[(usize, f64, f64)]) {
        self.s.copy_from_slice(s);
        self.sdot.copy_from_slice(sdot);
        for &(dof, lo, hi) in clipped {
            self.s[dof] = self.s[dof].clamp(lo, hi);
        }
    }

    /// Kinematics, twists, twist derivatives and rotation errors of the measured frames at
    /// `(s, sdot)`.
    fn linearize(
        &mut self,
        model: &Model,
        frames: &[usize],
        pattern: &[bool],
        base_pose: &Pose,
        base_twist: &[f64],
        m: &LinkMeasurement<'_>,
    ) {
        let n = model.dofs();
        let d = frames.len();
        forward_kinematics(model, &mut self.data, base_pose, &self.s);
        forward_velocity(model, &mut self.data, base_twist, &self.sdot);
        for (i, &f) in frames.iter().enumerate() {
            if !pattern[6 * i..6 * i + 6].iter().any(|&m| m) && !pattern[6 * d + i] {
                continue;
            }
            if pattern[6 * d + i] {
                let rot = frame_pose(model, &self.data, f).rot;
                let measured = Matrix3::from_row_slice(&m.rotation[9 * i..9 * i + 9]);
                let error = log_so3(&(rot * measured.transpose()));
                self.rotation_error[3 * i..3 * i + 3].copy_from_slice(error.as_slice());
            }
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
    }
}

impl Program {
    /// Whether a one-sided program's solution `s` is beyond a limit it has no row for.
    fn crosses_far_limit(&self, s: &[f64]) -> bool {
        !self.two_sided
            && self
                .limits
                .iter()
                .zip(&self.sign)
                .any(
                    |(&(dof, lo, hi), &sign)| {
                        if sign > 0.0 {
                            s[dof] < lo
                        } else {
                            s[dof] > hi
                        }
                    },
                )
    }

    /// Writes `q`, `A` and `b` for the linearisation in `work`, the objective still measured
    /// from the prediction `(s̃, ṡ̃)`.
    fn update(
        &mut self,
        work: &Workspace,
        s_pred: &[f64],
        sdot_pred: &[f64],
        m: &LinkMeasurement<'_>,
    ) {
        let (measured, mask) = (m.twist, m.mask);
        let n = s_pred.len();
        let (qs, qv) = self.q.split_at_mut(self.positions.len());
        let (ps, pv) = self.p_values.split_at(self.positions.len());
        for (c, &j) in self.positions.iter().enumerate() {
            qs[c] = ps[c] * (work.s[j] - s_pred[j]);
        }
        for (c, &j) in self.velocities.iter().enumerate() {
            qv[c] = pv[c] * (work.sdot[j] - sdot_pred[j]);
        }
        for (l, &(dof, lo, hi)) in self.limits.iter().enumerate() {
            let (up, down) = (hi - work.s[dof], work.s[dof] - lo);
            if self.two_sided {
                self.b[2 * l] = up;
                self.b[2 * l + 1] = down;
            } else if up <= down {
                (self.sign[l], self.b[l]) = (1.0, up);
            } else {
                (self.sign[l], self.b[l]) = (-1.0, down);
            }
        }
        // A rotation's residual after a step `Δs` is `log(R Rₘᵀ) + J_ω Δs` to first order
        // (turning joint j by δ turns the frame by `δ ∂ω/∂ṡⱼ` in the world frame).
        for &(row, frame, c) in &self.residual_rows {
            self.b[row] = if c >= 6 {
                m.rotation_mask[frame] * work.rotation_error[3 * frame + c - 6]
            } else {
                let k = 6 * frame + c;
                mask[k] * (work.twist[k] - measured[k])
            };
        }
        for (value, entry) in self.a_values.iter_mut().zip(&self.entries) {
            *value = match *entry {
                Entry::Limit(l, lower) => {
                    if lower {
                        -self.sign[l]
                    } else {
                        self.sign[l]
                    }
                }
                Entry::Twist {
                    frame,
                    row,
                    dof,
                    by_velocity,
                } => {
                    let derivative = if by_velocity {
                        &work.dv_dsdot
                    } else {
                        &work.dv_ds
                    };
                    -mask[6 * frame + row] * derivative[6 * n * frame + row * n + dof]
                }
                Entry::Rotation { frame, axis, dof } => {
                    -m.rotation_mask[frame] * work.dv_dsdot[6 * n * frame + (3 + axis) * n + dof]
                }
                Entry::Slack => -1.0,
            };
        }
    }
}

impl<'a> LinkMeasurement<'a> {
    /// The measurement of row `i` of many (states, or the frames of a sequence) held one after
    /// another, for `d` frames each.
    pub fn row(&self, d: usize, i: usize) -> LinkMeasurement<'a> {
        let rotated = !self.rotation.is_empty();
        LinkMeasurement {
            twist: &self.twist[6 * d * i..6 * d * (i + 1)],
            mask: &self.mask[6 * d * i..6 * d * (i + 1)],
            rotation: if rotated {
                &self.rotation[9 * d * i..9 * d * (i + 1)]
            } else {
                &[]
            },
            rotation_mask: if rotated {
                &self.rotation_mask[d * i..d * (i + 1)]
            } else {
                &[]
            },
        }
    }

    /// Checks the lengths of `count` rows of `d` frames (`rows` names them: "N" states, "T"
    /// frames).
    pub fn check_rows(&self, count: usize, d: usize, rows: &str) -> Result<()> {
        if self.rotation.is_empty() != self.rotation_mask.is_empty() {
            return Err(KinError::InvalidArguments {
                message: "link_rotation and rotation_mask go together".into(),
            });
        }
        expect_len(
            "link_velocity",
            self.twist.len(),
            6 * d * count,
            format!("{rows} x frames x 6"),
        )?;
        expect_len(
            "mask",
            self.mask.len(),
            6 * d * count,
            format!("{rows} x frames x 6"),
        )?;
        if !self.rotation.is_empty() {
            expect_len(
                "link_rotation",
                self.rotation.len(),
                9 * d * count,
                format!("{rows} x frames x 3 x 3"),
            )?;
            expect_len(
                "rotation_mask",
                self.rotation_mask.len(),
                d * count,
                format!("{rows} x frames"),
            )?;
        }
        Ok(())
    }
}

/// Checks a step's [`LinkMeasurement`] for `d` frames: lengths, finite values, weights
/// `>= 0`, rotations that are rotations.
fn check_link_measurement(m: &LinkMeasurement<'_>, d: usize) -> Result<()> {
    m.check_rows(1, d, "1")?;
    for (name, v) in [("link_velocity", m.twist), ("link_rotation", m.rotation)] {
        if v.iter().any(|x| !x.is_finite()) {
            return Err(KinError::NonFinite { name, state: 0 });
        }
    }
    for (name, w) in [("mask", m.mask), ("rotation_mask", m.rotation_mask)] {
        if w.iter().any(|w| !(w.is_finite() && *w >= 0.0)) {
            return Err(invalid(name, "must be finite and >= 0"));
        }
    }
    for (i, r) in m.rotation.chunks_exact(9).enumerate() {
        check_rotation(&Matrix3::from_row_slice(r)).map_err(|reason| KinError::InvalidValue {
            name: "link_rotation",
            at: format!("frame {i}"),
            reason,
        })?;
    }
    Ok(())
}

/// The inputs of a batch of independent refinement problems (flat, row-major, state-major):
/// `base_pose` N x 16, `base_twist` N x 6, and the links' measurements of the N states one
/// after another ([`LinkMeasurement::row`]).
#[derive(Debug, Clone, Copy)]
pub struct RefineBatch<'a> {
    pub base_pose: &'a [f64],
    pub base_twist: &'a [f64],
    pub links: LinkMeasurement<'a>,
}

/// State `i`'s row of a flat array of rows of `width` numbers.
fn at(a: &[f64], width: usize, i: usize) -> &[f64] {
    &a[width * i..width * (i + 1)]
}

/// States per rayon task: each task builds one [`Refiner`] (a Clarabel setup), so tasks must
/// hold enough solves to amortise it.
const STATES_PER_TASK: usize = 16;

/// Refines N predicted states `s`, `sdot` (each N x n, n the model's dofs less the context
/// joints; overwritten) in parallel; one status per state. Inputs are validated before any
/// state is touched.
pub fn refine_batch(
    model: &Model,
    frames: &[usize],
    options: &RefineOptions,
    batch: &RefineBatch<'_>,
    s: &mut [f64],
    sdot: &mut [f64],
) -> Result<Vec<RefineStatus>> {
    // Built once here so that option errors surface first, before the parallel part.
    Refiner::new(model, frames, options.clone())?;
    let n = model.dofs() - options.context_prior.len();
    let d = frames.len();
    let count = batch.base_pose.len() / 16;
    expect_len("base_pose", batch.base_pose.len(), 16 * count, "N x 4 x 4")?;
    expect_len("base_twist", batch.base_twist.len(), 6 * count, "N x 6")?;
    expect_len("s", s.len(), n * count, "N x joints")?;
    expect_len("sdot", sdot.len(), n * count, "N x joints")?;
    batch.links.check_rows(count, d, "N")?;
    for (state, h) in batch.base_pose.chunks_exact(16).enumerate() {
        check_homogeneous(h).map_err(|reason| KinError::InvalidBasePose { state, reason })?;
    }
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
                    let m = batch.links.row(d, i);
                    refiner
                        .refine(model, &pose, at(batch.base_twist, 6, i), s, sdot, &m)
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
