//! Multi-target inverse kinematics: weighted position and orientation targets on any frames
//! (links or sensor frames), solved over the floating base (optionally) and the joints by damped
//! least squares (Levenberg–Marquardt) on the crate's own FK and MIXED Jacobian columns.
//!
//! Per time step the cost is
//! `C(q) = Σ_l w_p,l |p*_l - p_l(q)|² + w_o,l |log(R*_l R_l(q)ᵀ)|² + μ |q ⊖ q_prev|²`.
//! The weights multiply *squared* errors (as in the physics loss); the
//! orientation error is the rotation vector of `R* Rᵀ` in the world frame, matching the MIXED
//! angular Jacobian rows, with its exact Gauss–Newton Jacobian `J_r⁻¹(e_o) J_ang` (`J_r` the
//! right Jacobian of SO(3)). The last term, `μ` the `regularization`, pulls towards the previous
//! time step's solution `q_prev` (`|p_B - p_prev|² + |log(R_prev R_Bᵀ)|² + |s - s_prev|²`, metres
//! and radians): degrees of freedom the targets determine weakly or not at all stay where they
//! were instead of drifting, at the price of a lag of the determined ones of about `μ/σ²` of
//! their motion per step (`σ²` their curvature in the cost; `μ = 0` removes it). The first time
//! step of a sequence has no previous solution: there `μ` only damps the steps, so a single
//! frame is solved without bias.
//!
//! Each linearisation solves `(JᵀWJ + μ I + λ I) Δ = JᵀW r + μ (q_prev ⊖ q)` (the terms in `μ`
//! are the prior's), with `λ` adapted from the ratio of the actual to the predicted decrease
//! (Nielsen's rule): a step is accepted if it lowers the cost, otherwise `λ` grows and the step
//! is solved again. Unknowns are `Δ = (Δp_B, Δω_B, Δs)`, applied on SE(3) consistently with
//! MIXED velocities: `p_B += Δp_B`, `R_B = exp(Δω_B) R_B`, `s += Δs`.
//!
//! Joint limits are a box: a joint on a bound that the gradient pushes outwards is frozen for
//! that linearisation, and the step of the others is a primal active-set pass (see
//! [`IkSolver::solve_step`]), so every trial state is feasible and the solution of a target
//! outside the reachable box lies on the bound with the other joints optimal for it.
//!
//! Stops (converged) when a step moves no coordinate by more than `tolerance`, or an accepted
//! step lowers the cost by at most `tolerance · (1 + C)`; otherwise after `max_iterations` steps
//! tried. Gauss–Newton is a local method: each sequence's first step needs a start in the basin
//! of the solution (everyday poses from the zero pose are, with the base from
//! [`IkSolver::align_base`]); later steps warm-start from the previous solution.
//!
//! `JᵀWJ` of a tree has the sparsity of the mass matrix: entry `(i, j)` is non-zero only if one
//! of the unknowns is an ancestor of the other (a frame's Jacobian columns are its support, one
//! root path, and the base is an ancestor of every joint). With parents numbered before children
//! it factors as `LᵀL` without fill-in (Featherstone's LTL factorisation), in `O(Σ depth²)`
//! instead of `O(n³)`. All buffers live in [`IkSolver`], allocated once per sequence.
//!
//! [`inverse_kinematics_batch`] validates a batch of sequences ([`IkProblem`]) and solves them in
//! parallel, one [`IkSolver`] per sequence.

mod batch;

use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::columns::motion_column;
use crate::data::Data;
use crate::kinematics::{forward_kinematics, frame_pose};
use crate::model::Model;
use crate::pose::Pose;

pub use batch::{inverse_kinematics_batch, IkProblem, IkSolution};

/// Solver settings (see the module documentation for the method).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    /// `μ`, the weight of the pull towards the previous time step's solution (cost units per
    /// m² or rad²), `>= 0`.
    pub regularization: f64,
    /// Most steps tried per time step (accepted or rejected).
    pub max_iterations: usize,
    /// Converged when a step moves no coordinate by more than this (m or rad), or an accepted
    /// step lowers the cost by at most `tolerance · (1 + C)`: absolute in cost units (m², rad²)
    /// below 1, relative above. The default 1e-10 is (10 µm)² or (10 µrad)².
    pub tolerance: f64,
}

impl Default for IkOptions {
    fn default() -> IkOptions {
        IkOptions {
            regularization: 1e-4,
            max_iterations: 50,
            tolerance: 1e-10,
        }
    }
}

/// Target values and their weights for the solver's `L` frames: `values` is `L x width`
/// (3 for positions, 9 for row-major rotations), `weights` is `L`. A weight of 0 switches a
/// target off, and its value is then never read (it may be NaN).
#[derive(Debug, Clone, Copy)]
pub struct Targets<'a> {
    pub values: &'a [f64],
    pub weights: &'a [f64],
}

/// The targets of one time step; `None` means no target of that kind on any frame.
#[derive(Debug, Clone, Copy, Default)]
pub struct StepTargets<'a> {
    pub positions: Option<Targets<'a>>,
    pub orientations: Option<Targets<'a>>,
}

impl StepTargets<'_> {
    fn position(&self, l: usize) -> Option<(f64, Vector3<f64>)> {
        let t = self.positions?;
        let w = t.weights[l];
        (w > 0.0).then(|| (w, Vector3::from_column_slice(&t.values[3 * l..3 * l + 3])))
    }

    fn orientation(&self, l: usize) -> Option<(f64, Matrix3<f64>)> {
        let t = self.orientations?;
        let w = t.weights[l];
        (w > 0.0).then(|| (w, Matrix3::from_row_slice(&t.values[9 * l..9 * l + 9])))
    }
}

/// How one time step ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IkStatus {
    /// Steps tried (accepted or rejected).
    pub iterations: usize,
    /// Whether a tolerance test stopped the solver (rather than `max_iterations`).
    pub converged: bool,
}

// ------------------------------------------------------------------------------ SO(3) helpers

pub use crate::pose::{log_so3, rotation_angle};

/// `J_r⁻¹(φ) = I + ½[φ]× + (1/θ² - cot(θ/2)/(2θ)) [φ]×²`, the inverse right Jacobian of SO(3):
/// `log(exp(φ) exp(ε)) ≈ φ + J_r⁻¹(φ) ε`.
pub fn right_jacobian_inverse(phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta = phi.norm();
    let coefficient = if theta < 1e-4 {
        1.0 / 12.0 + theta * theta / 720.0
    } else {
        1.0 / (theta * theta) - 1.0 / (2.0 * theta * (0.5 * theta).tan())
    };
    let k = phi.cross_matrix();
    Matrix3::identity() + 0.5 * k + coefficient * (k * k)
}

// ------------------------------------------------------------------------------ unknowns

const NONE: usize = usize::MAX;

/// `λ` after a rejection from 0, relative to the largest diagonal entry of `JᵀWJ`.
const LAMBDA_FLOOR: f64 = 1e-6;

/// The unknowns of one problem: the base increment `(Δp, Δω)` (6, if solved) then one per node
/// in the model's topological node order, with their bounds and their ancestors in the tree the
/// sparse factorisation follows (each base unknown is the parent of the next, the last one the
/// parent of the root joints).
///
/// A symmetric matrix on this tree is stored as a diagonal and, per unknown `k`, one row of
/// off-diagonal entries `(k, i)` for its strict ancestors `i`, nearest first. An ancestor's row
/// is then a suffix of its descendant's, which makes the factorisation a sequence of axpys.
#[derive(Debug, Clone)]
struct Layout {
    solve_base: bool,
    /// Index of node 0's unknown: 6 with the base, else 0.
    offset: usize,
    /// `ancestors[start[k]..start[k + 1]]`: the strict ancestors of unknown `k`, nearest first;
    /// the same range holds row `k` of the off-diagonal storage.
    start: Vec<usize>,
    ancestors: Vec<usize>,
    /// For node unknowns, the joint's index in `s` (`NONE` for the base).
    dof: Vec<usize>,
    lower: Vec<f64>,
    upper: Vec<f64>,
}

impl Layout {
    fn new(model: &Model, solve_base: bool) -> Layout {
        let offset: usize = if solve_base { 6 } else { 0 };
        let limits = model.joint_limits();
        let mut parent: Vec<usize> = (0..offset)
            .map(|u| u.checked_sub(1).unwrap_or(NONE))
            .collect();
        let mut layout = Layout {
            solve_base,
            offset,
            start: vec![0],
            ancestors: Vec::new(),
            dof: vec![NONE; offset],
            lower: vec![f64::NEG_INFINITY; offset],
            upper: vec![f64::INFINITY; offset],
        };
        let base_parent = offset.checked_sub(1).unwrap_or(NONE);
        for node in &model.nodes {
            parent.push(node.parent.map_or(base_parent, |p| offset + p));
            layout.dof.push(node.dof);
            layout.lower.push(limits[node.dof].0);
            layout.upper.push(limits[node.dof].1);
        }
        for &p in &parent {
            if p != NONE {
                layout.ancestors.push(p);
                let chain = layout.start[p]..layout.start[p + 1];
                layout.ancestors.extend_from_within(chain);
            }
            layout.start.push(layout.ancestors.len());
        }
        layout
    }

    fn len(&self) -> usize {
        self.dof.len()
    }

    /// The range of unknown `k`'s ancestors and off-diagonal row.
    fn row(&self, k: usize) -> std::ops::Range<usize> {
        self.start[k]..self.start[k + 1]
    }
}

// ------------------------------------------------------------------------------ the solver

/// Solves IK time step after time step for a model and a list of frames; reuse one per sequence
/// so that its buffers are allocated once and each step warm-starts from the previous one.
#[derive(Debug, Clone)]
pub struct IkSolver<'m> {
    model: &'m Model,
    frames: Vec<usize>,
    layout: Layout,
    data: Data,
    /// `H` (diagonal and off-diagonal rows on the tree, see [`Layout`]).
    normal_diag: Vec<f64>,
    normal_off: Vec<f64>,
    /// The `LᵀL` factor of the damped, restricted `H`, same storage.
    factor_diag: Vec<f64>,
    factor_off: Vec<f64>,
    /// `JᵀW r`.
    gradient: Vec<f64>,
    /// The step `Δ`.
    step: Vec<f64>,
    /// Joints on a bound that the gradient pushes outwards, for the current linearisation.
    frozen: Vec<bool>,
    /// Unknowns held out of the current solve (frozen, or fixed on a bound they would cross),
    /// and their prescribed displacement.
    fixed: Vec<bool>,
    shift: Vec<f64>,
    /// The step being built by [`IkSolver::solve_step`].
    point: Vec<f64>,
    trial_s: Vec<f64>,
    /// One frame's Jacobian columns: unknown index and `(√w_p J_p; √w_o J_r⁻¹ J_ang)` column.
    columns: Vec<(usize, [f64; 6])>,
    /// The adaptive damping `λ`, carried from step to step.
    lambda: f64,
    /// `μ`, added to the diagonal of `H`.
    mu: f64,
    /// The weight of the prior in the cost: `μ`, or 0 on the first time step, which has no
    /// previous solution (there `μ` only damps the steps).
    pull: f64,
    solved_before: bool,
    /// The state the prior pulls towards: where the current time step started.
    anchor_base: Pose,
    anchor_s: Vec<f64>,
}

impl<'m> IkSolver<'m> {
    /// A solver for targets on `frames` (indices from [`Model::frame_indices`], assumed valid);
    /// `solve_base = false` keeps the base pose given to [`IkSolver::solve`].
    pub fn new(model: &'m Model, frames: &[usize], solve_base: bool) -> IkSolver<'m> {
        let layout = Layout::new(model, solve_base);
        let m = layout.len();
        IkSolver {
            model,
            frames: frames.to_vec(),
            data: Data::new(model),
            normal_diag: vec![0.0; m],
            normal_off: vec![0.0; layout.ancestors.len()],
            factor_diag: vec![0.0; m],
            factor_off: vec![0.0; layout.ancestors.len()],
            gradient: vec![0.0; m],
            step: vec![0.0; m],
            frozen: vec![false; m],
            fixed: vec![false; m],
            shift: vec![0.0; m],
            point: vec![0.0; m],
            trial_s: vec![0.0; model.dofs()],
            columns: Vec::with_capacity(m),
            lambda: 0.0,
            mu: 0.0,
            pull: 0.0,
            solved_before: false,
            anchor_base: Pose::IDENTITY,
            anchor_s: vec![0.0; model.dofs()],
            layout,
        }
    }

    /// Projects `s` onto the joint limits.
    pub fn clip(&self, s: &mut [f64]) {
        for (v, (lo, hi)) in s.iter_mut().zip(self.model.joint_limits()) {
            *v = v.clamp(*lo, *hi);
        }
    }

    /// A starting base pose from the targets: the weighted rigid alignment (Kabsch) of the
    /// frames at joint positions `s` under an identity base onto the targets (positions as
    /// points, orientations as three axis pairs each). Identity if there is no target.
    pub fn align_base(&mut self, targets: &StepTargets<'_>, s: &[f64]) -> Pose {
        forward_kinematics(self.model, &mut self.data, &Pose::IDENTITY, s);
        let (mut weight, mut model_sum, mut target_sum) = (0.0, Vector3::zeros(), Vector3::zeros());
        for l in 0..self.frames.len() {
            if let Some((w, target)) = targets.position(l) {
                let p = frame_pose(self.model, &self.data, self.frames[l]).pos;
                weight += w;
                model_sum += w * p;
                target_sum += w * target;
            }
        }
        let (model_centre, target_centre) = if weight > 0.0 {
            (model_sum / weight, target_sum / weight)
        } else {
            (Vector3::zeros(), Vector3::zeros())
        };
        let mut cross = Matrix3::zeros();
        let mut any = weight > 0.0;
        for l in 0..self.frames.len() {
            let pose = frame_pose(self.model, &self.data, self.frames[l]);
            if let Some((w, target)) = targets.position(l) {
                cross += w * (pose.pos - model_centre) * (target - target_centre).transpose();
            }
            if let Some((w, target)) = targets.orientation(l) {
                cross += w * pose.rot * target.transpose();
                any = true;
            }
        }
        if !any {
            return Pose::IDENTITY;
        }
        let svd = cross.svd(true, true);
        let rot = match (svd.u, svd.v_t) {
            (Some(u), Some(v_t)) if cross.iter().all(|v| v.is_finite()) => {
                let v = v_t.transpose();
                let d = (v * u.transpose()).determinant().signum();
                v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose()
            }
            _ => Matrix3::identity(),
        };
        Pose {
            rot,
            pos: target_centre - rot * model_centre,
        }
    }

    /// Solves one time step starting from `base` and `s` (projected onto the limits), and leaves
    /// the solution there. With `solve_base = false`, `base` is the given base pose and is kept.
    /// From the second call on, the regularisation pulls towards the state the call starts
    /// from: pass the previous step's solution (the warm start) for the documented behaviour.
    pub fn solve(
        &mut self,
        targets: &StepTargets<'_>,
        base: &mut Pose,
        s: &mut [f64],
        options: &IkOptions,
    ) -> IkStatus {
        self.clip(s);
        self.mu = options.regularization;
        self.pull = if self.solved_before { self.mu } else { 0.0 };
        self.solved_before = true;
        self.anchor_base = *base;
        self.anchor_s.copy_from_slice(s);
        forward_kinematics(self.model, &mut self.data, base, s);
        let mut cost = self.cost(targets, base, s);
        let mut status = IkStatus {
            iterations: 0,
            converged: false,
        };
        // Nielsen's update of λ from the gain ratio ρ = actual / predicted decrease.
        let mut growth = 2.0;
        'linearise: while status.iterations < options.max_iterations {
            let scale = self.linearise(targets, s);
            loop {
                status.iterations += 1;
                if let Some(predicted) = self.solve_step(self.lambda, s) {
                    let (trial_base, moved) = self.trial(base, s);
                    if moved <= options.tolerance {
                        status.converged = true;
                        break 'linearise;
                    }
                    forward_kinematics(self.model, &mut self.data, &trial_base, &self.trial_s);
                    let trial_cost = self.cost(targets, &trial_base, &self.trial_s);
                    if trial_cost < cost {
                        let (decrease, previous) = (cost - trial_cost, cost);
                        let rho = decrease / predicted;
                        self.lambda *= (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
                        growth = 2.0;
                        cost = trial_cost;
                        *base = trial_base;
                        s.copy_from_slice(&self.trial_s);
                        if decrease <= options.tolerance * (1.0 + previous) {
                            status.converged = true;
                            break 'linearise;
                        }
                        // The workspace now holds the accepted state: linearise there.
                        continue 'linearise;
                    }
                }
                // Rejected (or not positive definite): damp more, from a fraction of the
                // problem's own curvature if λ was 0.
                self.lambda = (self.lambda * growth).max(LAMBDA_FLOOR * scale.max(1.0));
                growth *= 2.0;
                if status.iterations >= options.max_iterations {
                    break 'linearise;
                }
            }
        }
        status
    }

    /// The unweighted errors at `(base, s)`: `|p* - p|` (m) and `|log(R* Rᵀ)|` (rad) per frame,
    /// whatever the weights (NaN where a target is NaN or where there is no target array).
    pub fn residuals(
        &mut self,
        targets: &StepTargets<'_>,
        base: &Pose,
        s: &[f64],
        position_error: &mut [f64],
        orientation_error: &mut [f64],
    ) {
        forward_kinematics(self.model, &mut self.data, base, s);
        for (l, &f) in self.frames.iter().enumerate() {
            let pose = frame_pose(self.model, &self.data, f);
            position_error[l] = targets.positions.map_or(f64::NAN, |t| {
                (Vector3::from_column_slice(&t.values[3 * l..3 * l + 3]) - pose.pos).norm()
            });
            orientation_error[l] = targets.orientations.map_or(f64::NAN, |t| {
                rotation_angle(
                    &(Matrix3::from_row_slice(&t.values[9 * l..9 * l + 9]) * pose.rot.transpose()),
                )
            });
        }
    }

    /// The prior's residuals `(p_a - p_B, log(R_a R_Bᵀ))` of the base, towards the anchor.
    fn base_prior(&self, base: &Pose) -> (Vector3<f64>, Vector3<f64>) {
        let a = &self.anchor_base;
        (a.pos - base.pos, log_so3(&(a.rot * base.rot.transpose())))
    }

    /// `C + μ |x ⊖ x_a|²` at `(base, s)`, whose forward kinematics the workspace holds.
    fn cost(&self, targets: &StepTargets<'_>, base: &Pose, s: &[f64]) -> f64 {
        let mut prior: f64 = s
            .iter()
            .zip(&self.anchor_s)
            .map(|(v, a)| (v - a) * (v - a))
            .sum();
        if self.layout.solve_base {
            let (dp, dw) = self.base_prior(base);
            prior += dp.norm_squared() + dw.norm_squared();
        }
        let mut cost = self.pull * prior;
        for (l, &f) in self.frames.iter().enumerate() {
            let (position, orientation) = (targets.position(l), targets.orientation(l));
            if position.is_none() && orientation.is_none() {
                continue;
            }
            let pose = frame_pose(self.model, &self.data, f);
            if let Some((w, target)) = position {
                cost += w * (target - pose.pos).norm_squared();
            }
            if let Some((w, target)) = orientation {
                let angle = rotation_angle(&(target * pose.rot.transpose()));
                cost += w * angle * angle;
            }
        }
        cost
    }

    /// Fills `H = JᵀWJ + μ I` and `g = JᵀWr + μ (x_a ⊖ x)` at `(data.base, s)`, the state the
    /// workspace holds, and freezes the joints that sit on a bound `g` pushes them through.
    /// Returns the largest diagonal entry of `JᵀWJ`.
    fn linearise(&mut self, targets: &StepTargets<'_>, s: &[f64]) -> f64 {
        let m = self.layout.len();
        self.normal_diag.fill(0.0);
        self.normal_off.fill(0.0);
        self.gradient.fill(0.0);
        for l in 0..self.frames.len() {
            let (position, orientation) = (targets.position(l), targets.orientation(l));
            if position.is_none() && orientation.is_none() {
                continue;
            }
            let frame = self.frames[l];
            let pose = frame_pose(self.model, &self.data, frame);
            // Weighted residual (√w_p e_p, √w_o e_o) and the maps of the Jacobian columns.
            let mut residual = [0.0; 6];
            let (mut wp, mut jr_inv) = (0.0, Matrix3::zeros());
            if let Some((w, target)) = position {
                wp = w.sqrt();
                let e = wp * (target - pose.pos);
                residual[..3].copy_from_slice(e.as_slice());
            }
            if let Some((w, target)) = orientation {
                let wo = w.sqrt();
                let e = log_so3(&(target * pose.rot.transpose()));
                jr_inv = wo * right_jacobian_inverse(&e);
                residual[3..].copy_from_slice((wo * e).as_slice());
            }
            let column = |lin: Vector3<f64>, ang: Vector3<f64>| {
                let (p, o) = (wp * lin, jr_inv * ang);
                [p.x, p.y, p.z, o.x, o.y, o.z]
            };
            self.columns.clear();
            for k in self.model.support(frame) {
                let c = motion_column(self.model, &self.data, k, &pose.pos);
                self.columns
                    .push((self.layout.offset + k, column(c.lin, c.ang)));
            }
            if self.layout.solve_base {
                // ṗ gains ω_B × (p - p_B), ω gains ω_B; ṗ gains ṗ_B.
                let lever = pose.pos - self.data.base.pos;
                for i in (0..3).rev() {
                    let e = Vector3::ith(i, 1.0);
                    self.columns.push((3 + i, column(e.cross(&lever), e)));
                }
                for i in (0..3).rev() {
                    self.columns
                        .push((i, column(Vector3::ith(i, 1.0), Vector3::zeros())));
                }
            }
            let add = match (position.is_some(), orientation.is_some()) {
                (true, false) => accumulate::<0, 3>,
                (false, true) => accumulate::<3, 6>,
                _ => accumulate::<0, 6>,
            };
            add(
                &self.columns,
                &residual,
                &self.layout,
                &mut self.gradient,
                &mut self.normal_diag,
                &mut self.normal_off,
            );
        }
        let mut scale: f64 = 0.0;
        if self.layout.solve_base {
            let (dp, dw) = self.base_prior(&self.data.base);
            for i in 0..3 {
                self.gradient[i] += self.pull * dp[i];
                self.gradient[3 + i] += self.pull * dw[i];
            }
        }
        for u in 0..m {
            scale = scale.max(self.normal_diag[u]);
            self.normal_diag[u] += self.mu;
            let dof = self.layout.dof[u];
            if dof != NONE {
                self.gradient[u] += self.pull * (self.anchor_s[dof] - s[dof]);
            }
            let g = self.gradient[u];
            self.frozen[u] = dof != NONE
                && ((s[dof] <= self.layout.lower[u] && g < 0.0)
                    || (s[dof] >= self.layout.upper[u] && g > 0.0));
        }
        scale
    }

    /// The step: a decrease of the damped model `-2Δᵀg + Δᵀ(H + λI)Δ` within the joint limits,
    /// by a primal active-set pass over the box. Frozen joints stay (`Δ = 0`). From `Δ = 0`,
    /// the model's minimiser over the free unknowns is approached along a segment until a joint
    /// meets its bound; that joint is fixed there and the minimiser of the rest computed again,
    /// until a minimiser is reached inside the box. The model decreases along every segment, so
    /// the step is a descent step. Returns the decrease the (undamped) model predicts,
    /// `2Δᵀg - ΔᵀHΔ`, or `None` if `H + λ I` is not numerically positive definite.
    fn solve_step(&mut self, lambda: f64, s: &[f64]) -> Option<f64> {
        let m = self.layout.len();
        self.fixed.copy_from_slice(&self.frozen);
        self.shift.fill(0.0);
        self.point.fill(0.0);
        for _ in 0..=m {
            if !self.factor(lambda) {
                return None;
            }
            self.substitute();
            // The first bound met on the segment point -> step.
            let mut blocking = None;
            let mut alpha: f64 = 1.0;
            for u in self.layout.offset..m {
                if self.fixed[u] {
                    continue;
                }
                let v = s[self.layout.dof[u]];
                let (from, to) = (v + self.point[u], v + self.step[u]);
                let bound = if to > self.layout.upper[u] {
                    self.layout.upper[u]
                } else if to < self.layout.lower[u] {
                    self.layout.lower[u]
                } else {
                    continue;
                };
                let a = ((bound - from) / (to - from)).clamp(0.0, 1.0);
                if a < alpha || blocking.is_none() {
                    alpha = a;
                    blocking = Some((u, bound - v));
                }
            }
            for (y, d) in self.point.iter_mut().zip(&self.step) {
                *y += alpha * (d - *y);
            }
            let Some((u, to_bound)) = blocking else {
                break;
            };
            self.fixed[u] = true;
            self.shift[u] = to_bound;
            self.point[u] = to_bound;
        }
        self.step.copy_from_slice(&self.point);
        Some(2.0 * dot(&self.step, &self.gradient) - self.quadratic_form(&self.step))
    }

    /// Factors `H + λ I` restricted to the free unknowns (fixed rows and columns become the
    /// identity) as `LᵀL` following the tree (Featherstone's LTL, no fill-in). `false` if it is
    /// not positive definite.
    fn factor(&mut self, lambda: f64) -> bool {
        let (layout, fixed) = (&self.layout, &self.fixed);
        let (diag, off) = (&mut self.factor_diag, &mut self.factor_off);
        for k in 0..layout.len() {
            diag[k] = if fixed[k] {
                1.0
            } else {
                self.normal_diag[k] + lambda
            };
            for r in layout.row(k) {
                let keep = !(fixed[k] || fixed[layout.ancestors[r]]);
                off[r] = if keep { self.normal_off[r] } else { 0.0 };
            }
        }
        for k in (0..layout.len()).rev() {
            let d = diag[k];
            if !(d > 0.0 && d.is_finite()) {
                return false;
            }
            let d = d.sqrt();
            diag[k] = d;
            let row = layout.row(k);
            // Rows of ancestors lie before row k.
            let (before, from_k) = off.split_at_mut(row.start);
            let row_k = &mut from_k[..row.len()];
            row_k.iter_mut().for_each(|v| *v /= d);
            for (t, &i) in layout.ancestors[row].iter().enumerate() {
                let a = row_k[t];
                diag[i] -= a * a;
                // Row i is the suffix of row k after i.
                for (target, v) in before[layout.row(i)].iter_mut().zip(&row_k[t + 1..]) {
                    *target -= a * v;
                }
            }
        }
        true
    }

    /// `step` from the factor: free unknowns solve `(H + λI) Δ = g - H_{free,fixed} shift`,
    /// fixed ones take their `shift`.
    fn substitute(&mut self) {
        let (layout, fixed, shift) = (&self.layout, &self.fixed, &self.shift);
        let (diag, off, x) = (&self.factor_diag, &self.factor_off, &mut self.step);
        for (u, x) in x.iter_mut().enumerate() {
            *x = if fixed[u] { 0.0 } else { self.gradient[u] };
        }
        // Only joints fixed while crossing a bound have a shift.
        let coupled = shift.iter().any(|v| *v != 0.0);
        for k in (0..layout.len()).filter(|_| coupled) {
            for r in layout.row(k) {
                let (i, a) = (layout.ancestors[r], self.normal_off[r]);
                match (fixed[k], fixed[i]) {
                    (false, true) => x[k] -= a * shift[i],
                    (true, false) => x[i] -= a * shift[k],
                    _ => {}
                }
            }
        }
        // Lᵀ y = b (leaves to root), then L x = y (root to leaves).
        for k in (0..layout.len()).rev() {
            x[k] /= diag[k];
            for r in layout.row(k) {
                x[layout.ancestors[r]] -= off[r] * x[k];
            }
        }
        for k in 0..layout.len() {
            for r in layout.row(k) {
                x[k] -= off[r] * x[layout.ancestors[r]];
            }
            x[k] /= diag[k];
        }
        for (u, x) in x.iter_mut().enumerate() {
            if fixed[u] {
                *x = shift[u];
            }
        }
    }

    /// `vᵀ H v` on the tree storage of `H`.
    fn quadratic_form(&self, v: &[f64]) -> f64 {
        let layout = &self.layout;
        (0..layout.len())
            .map(|k| {
                let off: f64 = layout
                    .row(k)
                    .map(|r| self.normal_off[r] * v[layout.ancestors[r]])
                    .sum();
                v[k] * (self.normal_diag[k] * v[k] + 2.0 * off)
            })
            .sum()
    }

    /// The state after `Δ` (joints projected onto their limits, into `trial_s`) and the largest
    /// coordinate change.
    fn trial(&mut self, base: &Pose, s: &[f64]) -> (Pose, f64) {
        let mut moved: f64 = 0.0;
        let mut trial_base = *base;
        if self.layout.solve_base {
            let dp = Vector3::from_column_slice(&self.step[..3]);
            let dw = Vector3::from_column_slice(&self.step[3..6]);
            moved = dp.amax().max(dw.amax());
            trial_base.pos += dp;
            trial_base.rot = Rotation3::new(dw).into_inner() * base.rot;
        }
        let offset = self.layout.offset;
        for u in offset..self.layout.len() {
            let dof = self.layout.dof[u];
            let v = (s[dof] + self.step[u]).clamp(self.layout.lower[u], self.layout.upper[u]);
            moved = moved.max((v - s[dof]).abs());
            self.trial_s[dof] = v;
        }
        // NaN must not pass for "no move".
        if moved.is_nan() || self.step.iter().any(|v| v.is_nan()) {
            moved = f64::INFINITY;
        }
        (trial_base, moved)
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Adds one frame's `JᵀJ` and `Jᵀr` over the rows `LO..HI` of its columns (0..3 positions,
/// 3..6 orientations, so that a frame with one kind of target costs half).
fn accumulate<const LO: usize, const HI: usize>(
    columns: &[(usize, [f64; 6])],
    residual: &[f64; 6],
    layout: &Layout,
    gradient: &mut [f64],
    diag: &mut [f64],
    off: &mut [f64],
) {
    let dot = |a: &[f64; 6], b: &[f64; 6]| (LO..HI).map(|i| a[i] * b[i]).sum::<f64>();
    // The columns are a root path, leaf first: those after column a are exactly the ancestors
    // of its unknown, in the order of its off-diagonal row.
    for (a, (ua, ja)) in columns.iter().enumerate() {
        gradient[*ua] += dot(ja, residual);
        diag[*ua] += dot(ja, ja);
        for (entry, (_, jb)) in off[layout.row(*ua)].iter_mut().zip(&columns[a + 1..]) {
            *entry += dot(ja, jb);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exp(w: Vector3<f64>) -> Matrix3<f64> {
        Rotation3::new(w).into_inner()
    }

    #[test]
    fn log_inverts_exp_at_every_angle() {
        for &angle in &[
            0.0,
            1e-9,
            1e-3,
            0.5,
            2.0,
            2.5,
            3.0,
            3.1,
            std::f64::consts::PI - 1e-7,
        ] {
            for axis in [
                Vector3::new(1.0, 0.0, 0.0),
                Vector3::new(0.3, -0.5, 0.8).normalize(),
                Vector3::new(-0.1, -0.2, -0.97).normalize(),
            ] {
                let w = axis * angle;
                let r = exp(w);
                let got = log_so3(&r);
                // Near π, exp is flat in the angle: compare rotations there, vectors elsewhere.
                assert!((exp(got) - r).abs().max() < 1e-12, "{w:?} -> {got:?}");
                if angle < 3.0 {
                    assert!((got - w).norm() < 1e-9, "{w:?} -> {got:?}");
                }
                assert!((rotation_angle(&r) - angle).abs() < 1e-9);
            }
        }
    }

    /// A small tree with revolute joints about several axes, a prismatic joint and a sensor.
    const TREE: &str = r#"<robot name="t">
      <link name="a"/><link name="b"/><link name="c"/><link name="d"/><link name="e"/>
      <joint name="j1" type="revolute"><parent link="a"/><child link="b"/>
        <origin xyz="0.1 0.2 0.3" rpy="0.3 -0.2 0.5"/><axis xyz="0 0 1"/>
        <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
      <joint name="j2" type="revolute"><parent link="b"/><child link="c"/>
        <origin xyz="0.4 0 0"/><axis xyz="0.6 0.8 0"/>
        <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
      <joint name="j3" type="prismatic"><parent link="c"/><child link="d"/>
        <origin xyz="0 0.3 0" rpy="1 0 0"/><axis xyz="1 0 0"/>
        <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
      <joint name="j4" type="continuous"><parent link="b"/><child link="e"/>
        <origin xyz="0 0 0.5"/><axis xyz="1 0 0"/></joint>
      <sensor name="imu" type="accelerometer"><parent link="d"/>
        <origin xyz="0.1 0.1 0" rpy="0 0.4 0"/></sensor>
    </robot>"#;

    /// Far, inconsistent targets on every frame of [`TREE`] (weight 0 on one of each kind).
    struct Problem {
        positions: Vec<f64>,
        orientations: Vec<f64>,
        position_weights: Vec<f64>,
        orientation_weights: Vec<f64>,
    }

    impl Problem {
        fn new(l: usize) -> Problem {
            let mut orientations = Vec::new();
            for k in 0..l {
                let r = exp(Vector3::new(0.5 * k as f64, 1.0 - 0.3 * k as f64, 2.0));
                orientations.extend((0..9).map(|i| r[(i / 3, i % 3)]));
            }
            let position_weights: Vec<f64> = [1.0, 0.5, 2.0, 0.0, 1.5, 0.7][..l].to_vec();
            Problem {
                positions: (0..3 * l)
                    .map(|i| ((i * 7 % 11) as f64 - 5.0) * 0.1)
                    .collect(),
                orientations,
                orientation_weights: position_weights.iter().rev().copied().collect(),
                position_weights,
            }
        }

        fn targets(&self) -> StepTargets<'_> {
            StepTargets {
                positions: Some(Targets {
                    values: &self.positions,
                    weights: &self.position_weights,
                }),
                orientations: Some(Targets {
                    values: &self.orientations,
                    weights: &self.orientation_weights,
                }),
            }
        }
    }

    /// The step solves `(H + λI) Δ = g` (checked against a dense product) when no bound is hit.
    #[test]
    fn the_sparse_factorisation_solves_the_damped_normal_equations() {
        let model = Model::from_urdf_str(TREE, None).unwrap();
        let frames: Vec<usize> = (0..6).collect();
        let problem = Problem::new(frames.len());
        let targets = problem.targets();
        for solve_base in [true, false] {
            let mut solver = IkSolver::new(&model, &frames, solve_base);
            solver.mu = 0.01;
            let base = Pose {
                rot: exp(Vector3::new(-0.4, 0.3, 0.9)),
                pos: Vector3::new(0.1, -0.2, 0.3),
            };
            let s = [0.7, -1.1, 0.4, 2.0];
            solver.anchor_s.copy_from_slice(&s);
            solver.anchor_base = base;
            forward_kinematics(&model, &mut solver.data, &base, &s);
            solver.linearise(&targets, &s);
            let lambda = 0.3;
            solver.solve_step(lambda, &s).unwrap();
            let layout = &solver.layout;
            let m = layout.len();
            let mut dense = vec![vec![0.0; m]; m];
            for (k, d) in solver.normal_diag.iter().enumerate() {
                dense[k][k] = d + lambda;
                for r in layout.row(k) {
                    let i = layout.ancestors[r];
                    dense[k][i] = solver.normal_off[r];
                    dense[i][k] = solver.normal_off[r];
                }
            }
            for (k, row) in dense.iter().enumerate() {
                let product: f64 = row.iter().zip(&solver.step).map(|(a, x)| a * x).sum();
                let g = solver.gradient[k];
                assert!(
                    (product - g).abs() < 1e-10 * (1.0 + g.abs()),
                    "row {k}: {product} vs {g}"
                );
            }
        }
    }

    /// `g` of the linearisation is `-½ ∂(C + μ|x ⊖ x_a|²)/∂x` (finite differences, on the
    /// SE(3) increments of the base), for far, inconsistent targets.
    #[test]
    fn linearisation_gradient_matches_finite_differences_of_the_cost() {
        let model = Model::from_urdf_str(TREE, None).unwrap();
        let frames: Vec<usize> = (0..6).collect();
        let problem = Problem::new(frames.len());
        let targets = problem.targets();
        let mut solver = IkSolver::new(&model, &frames, true);
        (solver.mu, solver.pull) = (0.3, 0.3);
        solver.anchor_base = Pose {
            rot: exp(Vector3::new(0.1, 0.2, -0.3)),
            pos: Vector3::new(0.2, 0.0, 0.1),
        };
        solver.anchor_s.copy_from_slice(&[0.2, -0.1, 0.3, 0.5]);
        let base = Pose {
            rot: exp(Vector3::new(-0.4, 0.3, 0.9)),
            pos: Vector3::new(0.1, -0.2, 0.3),
        };
        let s = [0.7, -1.1, 0.4, 2.0];
        let cost = |solver: &mut IkSolver<'_>, base: &Pose, s: &[f64]| {
            forward_kinematics(&model, &mut solver.data, base, s);
            solver.cost(&targets, base, s)
        };
        forward_kinematics(&model, &mut solver.data, &base, &s);
        solver.linearise(&targets, &s);
        let h = 1e-6;
        for u in 0..10 {
            let moved = |sign: f64| {
                let (mut b, mut q) = (base, s);
                match u {
                    0..=2 => b.pos[u] += sign * h,
                    3..=5 => b.rot = exp(Vector3::ith(u - 3, sign * h)) * base.rot,
                    _ => q[model.nodes[u - 6].dof] += sign * h,
                }
                (b, q)
            };
            let (bp, qp) = moved(1.0);
            let (bm, qm) = moved(-1.0);
            let fd = (cost(&mut solver, &bp, &qp) - cost(&mut solver, &bm, &qm)) / (2.0 * h);
            let g = solver.gradient[u];
            assert!(
                (-0.5 * fd - g).abs() < 1e-6 * (1.0 + g.abs()),
                "unknown {u}: fd {} vs g {g}",
                -0.5 * fd
            );
        }
    }

    #[test]
    fn right_jacobian_inverse_matches_finite_differences() {
        for phi in [
            Vector3::new(1e-6, 0.0, 0.0),
            Vector3::new(0.2, -0.1, 0.3),
            Vector3::new(1.0, 2.0, -0.5),
            Vector3::new(0.0, 0.0, 3.0),
        ] {
            let base = exp(phi);
            let jr_inv = right_jacobian_inverse(&phi);
            let h = 1e-6;
            for c in 0..3 {
                let e = Vector3::ith(c, h);
                let d = (log_so3(&(base * exp(e))) - log_so3(&(base * exp(-e)))) / (2.0 * h);
                let want: Vector3<f64> = jr_inv.column(c).into();
                assert!(
                    (d - want).norm() < 1e-6,
                    "{phi:?} column {c}: {d:?} vs {want:?}"
                );
            }
        }
    }
}
