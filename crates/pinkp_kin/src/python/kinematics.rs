//! Bindings of the kinematics (feature `python`): the `Model` class over [`crate::batch`] and
//! [`crate::ik`], and the batched physics loss. Arrays arrive as C-contiguous float64 (the Python
//! wrapper `pinkp.kinematics` converts and reshapes) and the GIL is released while Rust works.

use std::path::PathBuf;

use numpy::PyArray1;
use pyo3::prelude::*;

use super::conversions::{
    optional, out, slice, slice_mut, states, targets, Array, ArrayMut, IntoPy,
};
use crate::batch::{self, Inputs};
use crate::error::KinError;
use crate::ik::{self, IkOptions};
use crate::model::Model;
use crate::pose::{Placement, Pose};

/// The Rust kinematic model; use it through `pinkp.kinematics.KinematicModel`.
#[pyclass(name = "Model", module = "pinkp._pinkp_kin", frozen)]
pub(super) struct PyModel {
    pub(super) inner: Model,
}

/// `(parent, placement (16), revolute, axis (3), dof)` of a node; see `PyModel::structure`.
type StructureNode = (Option<usize>, Vec<f64>, bool, Vec<f64>, usize);
/// `(node, offset (16))` of a frame; see `PyModel::structure`.
type StructureFrame = (Option<usize>, Vec<f64>);
type Out<'py> = PyResult<Bound<'py, PyArray1<f64>>>;
type Out2<'py> = PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>)>;
/// `(s, base_pose, position_residual, orientation_residual, iterations, converged)`, flat.
type IkOut<'py> = PyResult<(
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<u32>>,
    Bound<'py, PyArray1<bool>>,
)>;

#[pymethods]
impl PyModel {
    /// `held`: joints left out of `joints`, held at these positions instead of zero.
    #[staticmethod]
    #[pyo3(signature = (text, joints=None, held=None))]
    fn from_urdf_string(
        py: Python<'_>,
        text: &str,
        joints: Option<Vec<String>>,
        held: Option<Vec<(String, f64)>>,
    ) -> PyResult<Self> {
        let held = held.unwrap_or_default();
        let inner = py
            .detach(|| Model::from_urdf_str_holding(text, joints.as_deref(), &held))
            .py_err()?;
        Ok(PyModel { inner })
    }

    #[staticmethod]
    #[pyo3(signature = (path, joints=None, held=None))]
    fn from_urdf_file(
        py: Python<'_>,
        path: PathBuf,
        joints: Option<Vec<String>>,
        held: Option<Vec<(String, f64)>>,
    ) -> PyResult<Self> {
        let held = held.unwrap_or_default();
        let inner = py
            .detach(|| Model::from_urdf_file_holding(&path, joints.as_deref(), &held))
            .py_err()?;
        Ok(PyModel { inner })
    }

    #[getter]
    fn name(&self) -> &str {
        self.inner.name()
    }

    #[getter]
    fn root_link(&self) -> &str {
        self.inner.root_link()
    }

    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.inner.joint_names().to_vec()
    }

    #[getter]
    fn link_names(&self) -> Vec<String> {
        self.inner.link_names().to_vec()
    }

    #[getter]
    fn dofs(&self) -> usize {
        self.inner.dofs()
    }

    /// `2n` numbers: lower and upper position limit of each joint (±inf when unbounded).
    #[getter]
    fn joint_limits<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let flat = self
            .inner
            .joint_limits()
            .iter()
            .flat_map(|&(lo, hi)| [lo, hi])
            .collect();
        out(py, flat)
    }

    #[getter]
    fn warnings(&self) -> Vec<String> {
        self.inner.warnings().to_vec()
    }

    /// `(name, type, parent link, 16 numbers of the row-major 4x4 pose in the link)` per sensor.
    #[getter]
    fn sensors(&self) -> Vec<(String, String, String, Vec<f64>)> {
        self.inner
            .sensors()
            .iter()
            .map(|s| {
                let mut pose = vec![0.0; 16];
                s.origin.write_homogeneous(&mut pose);
                (s.name.clone(), s.kind.clone(), s.link.clone(), pose)
            })
            .collect()
    }

    /// The tree as the recursions walk it, for implementations of the same kinematics
    /// elsewhere (`pinkp.kinematics_torch`): `(nodes, frames)`. A node, one per degree of
    /// freedom in topological order (parents first), is `(parent node or None for the floating
    /// base, 16 numbers of the row-major 4x4 pose of its joint frame at q = 0 in the parent
    /// node's frame, revolute (else prismatic), unit axis (3) in the joint frame, index in
    /// `s`)`; a frame, links in URDF order then sensors (the indices of `frame_indices`), is
    /// `(node or None, 16 numbers of its fixed pose in that node's frame)`. Fixed joints and the
    /// joints left out (at 0 or their held positions) are folded into these transforms.
    fn structure(&self) -> (Vec<StructureNode>, Vec<StructureFrame>) {
        let homogeneous = |pose: &Pose| {
            let mut out = vec![0.0; 16];
            pose.write_homogeneous(&mut out);
            out
        };
        let nodes = self
            .inner
            .nodes
            .iter()
            .map(|node| {
                let axis = node.kind.axis().vector();
                (
                    node.parent,
                    homogeneous(&placement_pose(&node.placement)),
                    node.kind.is_revolute(),
                    vec![axis.x, axis.y, axis.z],
                    node.dof,
                )
            })
            .collect();
        let frames = self
            .inner
            .frames
            .iter()
            .map(|frame| (frame.node, homogeneous(&frame.offset)))
            .collect();
        (nodes, frames)
    }

    fn frame_indices(&self, names: Vec<String>) -> PyResult<Vec<usize>> {
        self.inner.frame_indices(&names).py_err()
    }

    /// Writes frame poses and/or MIXED Jacobians into `poses` / `jacobians` (flat C-contiguous
    /// float64 arrays, N x L x 16 and N x L x 6 x (6 + n)), from one FK pass per state.
    #[pyo3(signature = (frames, base_pose, s, poses=None, jacobians=None))]
    fn poses_and_jacobians_into(
        &self,
        py: Python<'_>,
        frames: Vec<usize>,
        base_pose: Array<'_>,
        s: Array<'_>,
        mut poses: Option<ArrayMut<'_>>,
        mut jacobians: Option<ArrayMut<'_>>,
    ) -> PyResult<()> {
        let inputs = states(&base_pose, &s, None)?;
        let poses = poses.as_mut().map(|a| slice_mut("poses", a)).transpose()?;
        let jacobians = jacobians
            .as_mut()
            .map(|a| slice_mut("jacobians", a))
            .transpose()?;
        py.detach(|| {
            batch::poses_and_jacobians_into(&self.inner, &frames, &inputs, poses, jacobians)
        })
        .py_err()
    }

    fn twists<'py>(
        &self,
        py: Python<'py>,
        frames: Vec<usize>,
        base_pose: Array<'py>,
        base_twist: Array<'py>,
        s: Array<'py>,
        sdot: Array<'py>,
    ) -> Out<'py> {
        let inputs = states(&base_pose, &s, Some((&base_twist, &sdot)))?;
        Ok(out(
            py,
            py.detach(|| batch::twists_batch(&self.inner, &frames, &inputs))
                .py_err()?,
        ))
    }

    #[allow(clippy::too_many_arguments)]
    fn classical_accelerations<'py>(
        &self,
        py: Python<'py>,
        frames: Vec<usize>,
        base_pose: Array<'py>,
        base_twist: Array<'py>,
        base_acceleration: Array<'py>,
        s: Array<'py>,
        sdot: Array<'py>,
        sddot: Array<'py>,
    ) -> Out<'py> {
        let inputs = Inputs {
            base_acceleration: slice("base_acceleration", &base_acceleration)?,
            sddot: slice("sddot", &sddot)?,
            ..states(&base_pose, &s, Some((&base_twist, &sdot)))?
        };
        Ok(out(
            py,
            py.detach(|| batch::classical_accelerations_batch(&self.inner, &frames, &inputs))
                .py_err()?,
        ))
    }

    fn pose_derivatives<'py>(
        &self,
        py: Python<'py>,
        frames: Vec<usize>,
        base_pose: Array<'py>,
        s: Array<'py>,
    ) -> Out2<'py> {
        let inputs = states(&base_pose, &s, None)?;
        let (a, b) = py
            .detach(|| batch::pose_derivatives_batch(&self.inner, &frames, &inputs))
            .py_err()?;
        Ok((out(py, a), out(py, b)))
    }

    fn twist_derivatives<'py>(
        &self,
        py: Python<'py>,
        frames: Vec<usize>,
        base_pose: Array<'py>,
        base_twist: Array<'py>,
        s: Array<'py>,
        sdot: Array<'py>,
    ) -> Out2<'py> {
        let inputs = states(&base_pose, &s, Some((&base_twist, &sdot)))?;
        let (a, b) = py
            .detach(|| batch::twist_derivatives_batch(&self.inner, &frames, &inputs))
            .py_err()?;
        Ok((out(py, a), out(py, b)))
    }

    fn poses_vjp<'py>(
        &self,
        py: Python<'py>,
        frames: Vec<usize>,
        base_pose: Array<'py>,
        s: Array<'py>,
        grad_pos: Array<'py>,
        grad_rot: Array<'py>,
    ) -> Out<'py> {
        let inputs = states(&base_pose, &s, None)?;
        let (gp, gr) = (slice("grad_pos", &grad_pos)?, slice("grad_rot", &grad_rot)?);
        Ok(out(
            py,
            py.detach(|| batch::poses_vjp_batch(&self.inner, &frames, &inputs, gp, gr))
                .py_err()?,
        ))
    }

    #[allow(clippy::too_many_arguments)]
    fn twists_vjp<'py>(
        &self,
        py: Python<'py>,
        frames: Vec<usize>,
        base_pose: Array<'py>,
        base_twist: Array<'py>,
        s: Array<'py>,
        sdot: Array<'py>,
        grad_twist: Array<'py>,
    ) -> Out2<'py> {
        let inputs = states(&base_pose, &s, Some((&base_twist, &sdot)))?;
        let g = slice("grad_twist", &grad_twist)?;
        let (a, b) = py
            .detach(|| batch::twists_vjp_batch(&self.inner, &frames, &inputs, g))
            .py_err()?;
        Ok((out(py, a), out(py, b)))
    }

    /// See `ik::inverse_kinematics_batch`; arrays are flat (sequence, step, frame order).
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (frames, sequences, steps, positions, position_weights, orientations, orientation_weights, base_pose, initial_s, initial_base_pose, regularization, max_iterations, tolerance))]
    fn inverse_kinematics<'py>(
        &self,
        py: Python<'py>,
        frames: Vec<usize>,
        sequences: usize,
        steps: usize,
        positions: Option<Array<'py>>,
        position_weights: Option<Array<'py>>,
        orientations: Option<Array<'py>>,
        orientation_weights: Option<Array<'py>>,
        base_pose: Option<Array<'py>>,
        initial_s: Option<Array<'py>>,
        initial_base_pose: Option<Array<'py>>,
        regularization: f64,
        max_iterations: usize,
        tolerance: f64,
    ) -> IkOut<'py> {
        let problem = ik::IkProblem {
            frames: &frames,
            sequences,
            steps,
            positions: targets("positions", &positions, &position_weights)?,
            orientations: targets("orientations", &orientations, &orientation_weights)?,
            base_pose: optional("base_pose", &base_pose)?,
            initial_s: optional("initial_s", &initial_s)?,
            initial_base_pose: optional("initial_base_pose", &initial_base_pose)?,
            options: IkOptions {
                regularization,
                max_iterations,
                tolerance,
            },
        };
        let solution = py
            .detach(|| ik::inverse_kinematics_batch(&self.inner, &problem))
            .py_err()?;
        Ok((
            out(py, solution.s),
            out(py, solution.base_pose),
            out(py, solution.position_residual),
            out(py, solution.orientation_residual),
            PyArray1::from_vec(py, solution.iterations),
            PyArray1::from_vec(py, solution.converged),
        ))
    }
}

/// The transform a placement stands for, whatever its class.
fn placement_pose(placement: &Placement) -> Pose {
    match placement {
        Placement::Identity => Pose::IDENTITY,
        Placement::Translation(t) => Pose {
            rot: Pose::IDENTITY.rot,
            pos: *t,
        },
        Placement::General(p) => *p,
    }
}

/// See `batch::physics_loss_batch`: the physics loss of a batch whose state i is evaluated
/// with `models[model_of_state[i]]` (or `models[0]` for all when `model_of_state` is None);
/// returns `(fk, dk, grad_s_fk, grad_s_dk, grad_sdot_dk)`.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(signature = (models, frames, model_of_state, base_pose, base_twist, s, sdot, target_pos, target_rot, target_twist, pose_weight, twist_weight, with_twists))]
pub(super) fn physics_loss<'py>(
    py: Python<'py>,
    models: Vec<PyRef<'py, PyModel>>,
    frames: Vec<Vec<usize>>,
    model_of_state: Option<Vec<usize>>,
    base_pose: Array<'py>,
    base_twist: Array<'py>,
    s: Array<'py>,
    sdot: Array<'py>,
    target_pos: Array<'py>,
    target_rot: Array<'py>,
    target_twist: Array<'py>,
    pose_weight: Array<'py>,
    twist_weight: Array<'py>,
    with_twists: bool,
) -> PyResult<Vec<Bound<'py, PyArray1<f64>>>> {
    if models.is_empty() {
        return Err(KinError::InvalidArguments {
            message: "physics_loss needs at least one model".into(),
        })
        .py_err();
    }
    let inner: Vec<&Model> = models.iter().map(|m| &m.inner).collect();
    let set = batch::Models {
        models: &inner,
        of_state: model_of_state.as_deref(),
    };
    let inputs = states(&base_pose, &s, Some((&base_twist, &sdot)))?;
    let targets = batch::LossTargets {
        pos: slice("target_pos", &target_pos)?,
        rot: slice("target_rot", &target_rot)?,
        twist: slice("target_twist", &target_twist)?,
        pose_weight: slice("pose_weight", &pose_weight)?,
        twist_weight: slice("twist_weight", &twist_weight)?,
    };
    let arrays = py
        .detach(|| batch::physics_loss_batch(set, &frames, &inputs, &targets, with_twists))
        .py_err()?;
    Ok(arrays.into_iter().map(|a| out(py, a)).collect())
}
