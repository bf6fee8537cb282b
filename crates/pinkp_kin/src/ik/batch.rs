//! Multi-target inverse kinematics over a batch of sequences: the inputs validated, then the
//! sequences solved in parallel with rayon, each by one [`IkSolver`] warm-started from step to
//! step. Arrays are flat and row-major, like those of [`crate::batch`].

use rayon::prelude::*;

use super::{IkOptions, IkSolver, StepTargets, Targets};
use crate::batch::{check_frames, expect_len};
use crate::error::{KinError, Result};
use crate::model::Model;
use crate::pose::{check_homogeneous, Pose};

/// A batch of IK problems: `sequences` independent sequences (solved in parallel) of `steps`
/// time steps each (solved in order, each warm-started from the previous one), with targets on
/// `frames` (L). Arrays are flat and row-major: sequence, then step, then frame.
#[derive(Debug, Clone, Copy)]
pub struct IkProblem<'a> {
    pub frames: &'a [usize],
    pub sequences: usize,
    pub steps: usize,
    /// Values `S x T x L x 3` (m) and weights `S x T x L`.
    pub positions: Option<Targets<'a>>,
    /// Values `S x T x L x 9` (row-major rotations) and weights `S x T x L`.
    pub orientations: Option<Targets<'a>>,
    /// `S x T x 16`: the known base poses, which are then not solved.
    pub base_pose: Option<&'a [f64]>,
    /// `S x n`: each sequence's starting joints (default zeros), projected onto the limits.
    pub initial_s: Option<&'a [f64]>,
    /// `S x 16`: each sequence's starting base pose when it is solved (default: the rigid
    /// alignment of the first step's targets, see [`IkSolver::align_base`]).
    pub initial_base_pose: Option<&'a [f64]>,
    pub options: IkOptions,
}

/// The solutions of an [`IkProblem`], flat and row-major like its inputs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct IkSolution {
    /// `S x T x n`.
    pub s: Vec<f64>,
    /// `S x T x 16` (the given ones when the base is known).
    pub base_pose: Vec<f64>,
    /// `S x T x L`: `|p* - p|` (m) and `|log(R* Rᵀ)|` (rad), unweighted (NaN without a target).
    pub position_residual: Vec<f64>,
    pub orientation_residual: Vec<f64>,
    /// `S x T`.
    pub iterations: Vec<u32>,
    pub converged: Vec<bool>,
}

fn invalid(name: &'static str, at: String, reason: impl Into<String>) -> KinError {
    KinError::InvalidValue {
        name,
        at,
        reason: reason.into(),
    }
}

/// `a * b * ...`, or an error naming `name` when the sizes overflow.
fn product(name: &'static str, factors: &[usize]) -> Result<usize> {
    factors
        .iter()
        .try_fold(1usize, |acc, &f| acc.checked_mul(f))
        .ok_or_else(|| {
            invalid(
                name,
                String::new(),
                format!("the sizes {factors:?} overflow"),
            )
        })
}

/// A rotation target is checked as the rotation block of a rigid transform, so that one
/// tolerance (loose enough for float32) governs every matrix the crate accepts.
fn check_rotation(r: &[f64]) -> std::result::Result<(), String> {
    let mut h = [0.0; 16];
    for row in 0..3 {
        h[4 * row..4 * row + 3].copy_from_slice(&r[3 * row..3 * row + 3]);
    }
    h[15] = 1.0;
    check_homogeneous(&h)
}

fn check_rigid(name: &'static str, m: &[f64], at: impl Fn() -> String) -> Result<()> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err(invalid(
            name,
            at(),
            "contains a non-finite value (NaN or infinity)",
        ));
    }
    check_homogeneous(m)
        .map_err(|reason| invalid(name, at(), format!("not a rigid transform: {reason}")))
}

/// Checks one kind of target: lengths, weights finite and `>= 0`, and values finite (and
/// rotations proper) wherever they are weighted.
fn check_targets(
    model: &Model,
    problem: &IkProblem<'_>,
    targets: &Targets<'_>,
    (values, weights): (&'static str, &'static str),
    width: usize,
) -> Result<()> {
    let (s, t, l) = (problem.sequences, problem.steps, problem.frames.len());
    let count = product(weights, &[s, t, l])?;
    let detail = |w: usize| format!("{s} sequences x {t} steps x {l} frames x {w}");
    expect_len(
        values,
        targets.values.len(),
        product(values, &[count, width])?,
        detail(width),
    )?;
    expect_len(weights, targets.weights.len(), count, detail(1))?;
    let at = |k: usize| {
        let frame = model.frame_name(problem.frames[k % l]);
        format!(
            "sequence {}, step {}, frame '{frame}'",
            k / l / t,
            k / l % t
        )
    };
    for (k, &w) in targets.weights.iter().enumerate() {
        if !(w.is_finite() && w >= 0.0) {
            return Err(invalid(
                weights,
                at(k),
                format!("weights must be finite and >= 0, got {w}"),
            ));
        }
        if w == 0.0 {
            continue;
        }
        let value = &targets.values[k * width..(k + 1) * width];
        if value.iter().any(|v| !v.is_finite()) {
            let reason = "a weighted target is not finite; give it weight 0 to leave it out";
            return Err(invalid(values, at(k), reason));
        }
        if width == 9 {
            check_rotation(value)
                .map_err(|reason| invalid(values, at(k), format!("not a rotation: {reason}")))?;
        }
    }
    Ok(())
}

fn check_problem(model: &Model, problem: &IkProblem<'_>) -> Result<()> {
    let o = &problem.options;
    if !(o.regularization.is_finite() && o.regularization >= 0.0) {
        return Err(invalid(
            "regularization",
            String::new(),
            format!("must be finite and >= 0, got {}", o.regularization),
        ));
    }
    if !(o.tolerance.is_finite() && o.tolerance >= 0.0) {
        return Err(invalid(
            "tolerance",
            String::new(),
            format!("must be finite and >= 0, got {}", o.tolerance),
        ));
    }
    check_frames(model, problem.frames)?;
    if problem.positions.is_none() && problem.orientations.is_none() {
        return Err(invalid(
            "targets",
            String::new(),
            "give positions, orientations or both",
        ));
    }
    if let Some(t) = &problem.positions {
        check_targets(model, problem, t, ("positions", "position_weights"), 3)?;
    }
    if let Some(t) = &problem.orientations {
        check_targets(
            model,
            problem,
            t,
            ("orientations", "orientation_weights"),
            9,
        )?;
    }
    let (s, t, n) = (problem.sequences, problem.steps, model.dofs());
    if let Some(base) = problem.base_pose {
        let detail = format!("{s} sequences x {t} steps x 16");
        expect_len(
            "base_pose",
            base.len(),
            product("base_pose", &[s, t, 16])?,
            detail,
        )?;
        for (k, m) in base.chunks_exact(16).enumerate() {
            check_rigid("base_pose", m, || {
                format!("sequence {}, step {}", k / t, k % t)
            })?;
        }
        if problem.initial_base_pose.is_some() {
            return Err(invalid(
                "initial_base_pose",
                String::new(),
                "the base pose is given (base_pose), so it is not solved and takes no initial pose",
            ));
        }
    }
    if let Some(initial) = problem.initial_s {
        expect_len(
            "initial_s",
            initial.len(),
            product("initial_s", &[s, n])?,
            format!("{s} sequences x {n} joints"),
        )?;
        if let Some(k) = initial.iter().position(|v| !v.is_finite()) {
            return Err(invalid(
                "initial_s",
                format!("sequence {}", k / n.max(1)),
                "contains a non-finite value (NaN or infinity)",
            ));
        }
    }
    if let Some(initial) = problem.initial_base_pose {
        expect_len(
            "initial_base_pose",
            initial.len(),
            product("initial_base_pose", &[s, 16])?,
            format!("{s} sequences x 16"),
        )?;
        for (k, m) in initial.chunks_exact(16).enumerate() {
            check_rigid("initial_base_pose", m, || format!("sequence {k}"))?;
        }
    }
    Ok(())
}

/// The targets of step `t` of sequence `seq` (flat index `k = seq * T + t`).
fn step_targets<'a>(problem: &IkProblem<'a>, k: usize) -> StepTargets<'a> {
    let l = problem.frames.len();
    let slice = |t: &Option<Targets<'a>>, width: usize| {
        t.map(|t| Targets {
            values: &t.values[k * l * width..(k + 1) * l * width],
            weights: &t.weights[k * l..(k + 1) * l],
        })
    };
    StepTargets {
        positions: slice(&problem.positions, 3),
        orientations: slice(&problem.orientations, 9),
    }
}

/// Solves one sequence, warm-starting each step from the previous one's solution.
fn solve_sequence(model: &Model, problem: &IkProblem<'_>, seq: usize) -> IkSolution {
    let (t_count, l, n) = (problem.steps, problem.frames.len(), model.dofs());
    let solve_base = problem.base_pose.is_none();
    let mut solver = IkSolver::new(model, problem.frames, solve_base);
    let mut s = problem
        .initial_s
        .map_or_else(|| vec![0.0; n], |v| v[seq * n..(seq + 1) * n].to_vec());
    solver.clip(&mut s);
    let mut base = match (problem.initial_base_pose, t_count) {
        (Some(initial), _) => Pose::from_homogeneous(&initial[16 * seq..16 * (seq + 1)]),
        (None, 0) => Pose::IDENTITY,
        (None, _) => solver.align_base(&step_targets(problem, seq * t_count), &s),
    };
    let mut out = IkSolution {
        s: vec![0.0; t_count * n],
        base_pose: vec![0.0; t_count * 16],
        position_residual: vec![0.0; t_count * l],
        orientation_residual: vec![0.0; t_count * l],
        iterations: vec![0; t_count],
        converged: vec![false; t_count],
    };
    for t in 0..t_count {
        let k = seq * t_count + t;
        if let Some(given) = problem.base_pose {
            base = Pose::from_homogeneous(&given[16 * k..16 * (k + 1)]);
        }
        let targets = step_targets(problem, k);
        let status = solver.solve(&targets, &mut base, &mut s, &problem.options);
        solver.residuals(
            &targets,
            &base,
            &s,
            &mut out.position_residual[t * l..(t + 1) * l],
            &mut out.orientation_residual[t * l..(t + 1) * l],
        );
        out.s[t * n..(t + 1) * n].copy_from_slice(&s);
        base.write_homogeneous(&mut out.base_pose[16 * t..16 * (t + 1)]);
        out.iterations[t] = u32::try_from(status.iterations).unwrap_or(u32::MAX);
        out.converged[t] = status.converged;
    }
    out
}

/// Multi-target inverse kinematics over a batch of sequences (see [`crate::ik`] for the
/// method), after validating every input: shapes, weights finite and `>= 0`, weighted targets
/// finite, rotation targets proper rotations, base poses rigid, frames known, options in range.
pub fn inverse_kinematics_batch(model: &Model, problem: &IkProblem<'_>) -> Result<IkSolution> {
    check_problem(model, problem)?;
    let parts: Vec<IkSolution> = (0..problem.sequences)
        .into_par_iter()
        .map(|seq| solve_sequence(model, problem, seq))
        .collect();
    let mut out = IkSolution::default();
    for part in parts {
        out.s.extend(part.s);
        out.base_pose.extend(part.base_pose);
        out.position_residual.extend(part.position_residual);
        out.orientation_residual.extend(part.orientation_residual);
        out.iterations.extend(part.iterations);
        out.converged.extend(part.converged);
    }
    Ok(out)
}
