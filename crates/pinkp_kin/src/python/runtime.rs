//! Bindings of the run-time half (feature `python`): the refiner, the packed network and the
//! stream state, thin over [`crate::refine`], [`crate::network`] and [`crate::stream`]. The Python
//! package `pinkp.runtime` validates and shapes the arrays.

use numpy::PyArray1;
use pyo3::prelude::*;

use super::conversions::{out, parse_base_pose, slice, slice32, Array, Array32, IntoPy};
use super::kinematics::PyModel;
use crate::error::KinError;
use crate::model::Model;
use crate::network::{Dense, Network, Part, Precision, Standardize};
use crate::refine::{
    refine_batch, LinkMeasurement, RefineBatch, RefineOptions, RefineStatus, Refiner,
};
use crate::stream::{
    closed_loop, BufferSource, Measurement, Sequence, StepStatus, StillGate, Stream,
};

/// A dense layer as torch stores it: `(weight (outputs x inputs), bias (outputs))`.
type Layer<'py> = (Array32<'py>, Array32<'py>);
type Vector<'py> = Bound<'py, PyArray1<f64>>;
/// What became of a step's first predicted state, as Python sees it: `pinkp.runtime` maps it to
/// its `RefineKind` (a type across the boundary, not a text to parse).
#[pyclass(
    name = "StepKind",
    module = "pinkp._pinkp_kin",
    eq,
    eq_int,
    hash,
    frozen
)]
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub(super) enum PyStepKind {
    /// Pushed as the network predicted it (no refiner, or nothing measured).
    Predicted,
    /// Replaced by the refinement's solution.
    Solved,
    /// Left as predicted because the solver did not solve; the reason is its status.
    Fallback,
}

/// `(kind, reason)`: the reason is Clarabel's status on a fallback, else empty.
type Status = (PyStepKind, String);
/// `(s, sdot, (kind, reason), ood)`.
type Step<'py> = PyResult<(Vector<'py>, Vector<'py>, Status, f32)>;
/// `(s, sdot, (kind, reason))`.
type Refined<'py> = PyResult<(Vector<'py>, Vector<'py>, Status)>;

fn step_status(status: StepStatus) -> Status {
    match status {
        StepStatus::Predicted => (PyStepKind::Predicted, String::new()),
        StepStatus::Refined(RefineStatus::Solved) => (PyStepKind::Solved, String::new()),
        StepStatus::Refined(RefineStatus::Fallback(s)) => (PyStepKind::Fallback, format!("{s:?}")),
    }
}

/// A refinement's frames and options as Python passes them: one dict with every key
/// (`pinkp.runtime.refine.refine_options` writes it); weights default to 1 (docs/design.md §5).
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
pub(super) struct RefineSpec {
    frames: Vec<String>,
    epsilon: Vec<f64>,
    rotation_epsilon: Vec<f64>,
    position_weight: Option<Vec<f64>>,
    velocity_weight: Option<Vec<f64>>,
    relinearizations: usize,
    tolerance: f64,
    context_prior: Vec<f64>,
}

impl RefineSpec {
    /// The frame indices and options for `model`.
    fn resolve(self, model: &Model) -> PyResult<(Vec<usize>, RefineOptions)> {
        let indices = model.frame_indices(&self.frames).py_err()?;
        let n = model.dofs();
        let options = RefineOptions {
            position_weight: self.position_weight.unwrap_or_else(|| vec![1.0; n]),
            velocity_weight: self.velocity_weight.unwrap_or_else(|| vec![1.0; n]),
            epsilon: self.epsilon,
            rotation_epsilon: self.rotation_epsilon,
            relinearizations: self.relinearizations,
            tolerance: self.tolerance,
            context_prior: self.context_prior,
        };
        Ok((indices, options))
    }
}

/// A still gate as Python passes it (`pinkp.runtime.still.still_gate` writes it): see
/// `pinkp_kin::stream::StillGate`.
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
pub(super) struct StillSpec {
    parts: Vec<(Vec<usize>, Vec<usize>)>,
    angular_rate: f64,
    acceleration: f64,
    dt: f64,
}

impl From<StillSpec> for StillGate {
    fn from(s: StillSpec) -> StillGate {
        StillGate {
            parts: s.parts,
            angular_rate: s.angular_rate,
            acceleration: s.acceleration,
            dt: s.dt,
        }
    }
}

/// The joints the still gate `still` holds in each IMU window (`acc` windows x M x imus x 3,
/// `ori` windows x M x imus x 9): `windows x joints` flags (see `StillGate::held`).
#[pyfunction]
pub(super) fn still_held<'py>(
    py: Python<'py>,
    acc: Array<'py>,
    ori: Array<'py>,
    imus: usize,
    joints: usize,
    still: StillSpec,
) -> PyResult<Vec<bool>> {
    let windows = acc.as_array().shape().first().copied().unwrap_or(0);
    let gate = StillGate::from(still);
    let (acc, ori) = (slice("acc", &acc)?, slice("ori", &ori)?);
    py.detach(|| gate.held(acc, ori, windows, imus, joints))
        .py_err()
}

/// One refinement problem per step, built once; see `pinkp_kin::refine`.
#[pyclass(name = "Refiner", module = "pinkp._pinkp_kin")]
pub(super) struct PyRefiner {
    model: Model,
    inner: Refiner,
}

#[pymethods]
impl PyRefiner {
    #[new]
    fn new(model: PyRef<'_, PyModel>, refine: RefineSpec) -> PyResult<Self> {
        let model = model.inner.clone();
        let (frames, options) = refine.resolve(&model)?;
        let inner = Refiner::new(&model, &frames, options).py_err()?;
        Ok(PyRefiner { model, inner })
    }

    /// Clarabel's interior-point iterations in the last `refine` (0 without a cone program).
    #[getter]
    fn iterations(&self) -> u32 {
        self.inner.iterations()
    }

    /// `(s, sdot, (kind, reason))`: the refined state (the prediction on a fallback), kind
    /// `Solved` or `Fallback` (reason: Clarabel's status). `link_rotation` and
    /// `rotation_mask` (both or neither) add the frames' measured rotations.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (base_pose_, base_twist, s, sdot, link_velocity, mask, link_rotation=None, rotation_mask=None))]
    fn refine<'py>(
        &mut self,
        py: Python<'py>,
        base_pose_: Array<'py>,
        base_twist: Array<'py>,
        s: Array<'py>,
        sdot: Array<'py>,
        link_velocity: Array<'py>,
        mask: Array<'py>,
        link_rotation: Option<Array<'py>>,
        rotation_mask: Option<Array<'py>>,
    ) -> Refined<'py> {
        let pose = parse_base_pose(slice("base_pose", &base_pose_)?)?;
        let (mut s, mut sdot) = (slice("s", &s)?.to_vec(), slice("sdot", &sdot)?.to_vec());
        let twist = slice("base_twist", &base_twist)?;
        let (rotation, rotation_mask) = optional_rotation(&link_rotation, &rotation_mask)?;
        let m = LinkMeasurement {
            twist: slice("link_velocity", &link_velocity)?,
            mask: slice("mask", &mask)?,
            rotation,
            rotation_mask,
        };
        let (model, inner) = (&self.model, &mut self.inner);
        let status = py
            .detach(|| inner.refine(model, &pose, twist, &mut s, &mut sdot, &m))
            .py_err()?;
        Ok((
            out(py, s),
            out(py, sdot),
            step_status(StepStatus::Refined(status)),
        ))
    }
}

/// N independent refinements in parallel: `(s, sdot, statuses)`, flat N x n, a `(kind,
/// reason)` per state.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(signature = (model, refine, base_pose, base_twist, s, sdot, link_velocity, mask, link_rotation=None, rotation_mask=None))]
pub(super) fn refine_states<'py>(
    py: Python<'py>,
    model: PyRef<'py, PyModel>,
    refine: RefineSpec,
    base_pose: Array<'py>,
    base_twist: Array<'py>,
    s: Array<'py>,
    sdot: Array<'py>,
    link_velocity: Array<'py>,
    mask: Array<'py>,
    link_rotation: Option<Array<'py>>,
    rotation_mask: Option<Array<'py>>,
) -> PyResult<(Vector<'py>, Vector<'py>, Vec<Status>)> {
    let model = &model.inner;
    let (frames, options) = refine.resolve(model)?;
    let (rotation, rotation_mask) = optional_rotation(&link_rotation, &rotation_mask)?;
    let batch = RefineBatch {
        base_pose: slice("base_pose", &base_pose)?,
        base_twist: slice("base_twist", &base_twist)?,
        links: LinkMeasurement {
            twist: slice("link_velocity", &link_velocity)?,
            mask: slice("mask", &mask)?,
            rotation,
            rotation_mask,
        },
    };
    let (mut s, mut sdot) = (slice("s", &s)?.to_vec(), slice("sdot", &sdot)?.to_vec());
    let statuses = py
        .detach(|| refine_batch(model, &frames, &options, &batch, &mut s, &mut sdot))
        .py_err()?;
    let statuses = statuses
        .into_iter()
        .map(|st| step_status(StepStatus::Refined(st)))
        .collect();
    Ok((out(py, s), out(py, sdot), statuses))
}

/// The buffer source of an optional CLIK time step (seconds per frame): CLIK with one,
/// the (refined) prediction without.
fn buffer_source(clik_dt: Option<f64>) -> BufferSource {
    clik_dt.map_or(BufferSource::Prediction, |dt| BufferSource::Clik { dt })
}

/// The measured rotations and their weights, both given or both absent (empty slices).
fn optional_rotation<'a>(
    rotation: &'a Option<Array<'_>>,
    mask: &'a Option<Array<'_>>,
) -> PyResult<(&'a [f64], &'a [f64])> {
    match (rotation, mask) {
        (Some(r), Some(m)) => Ok((slice("link_rotation", r)?, slice("rotation_mask", m)?)),
        (None, None) => Ok((&[], &[])),
        _ => Err(KinError::InvalidArguments {
            message: "link_rotation and rotation_mask go together".into(),
        })
        .py_err(),
    }
}

fn dense(
    name: &str,
    layer: &Layer<'_>,
    inputs: usize,
    elu: bool,
    precision: Precision,
) -> PyResult<Dense> {
    let (w, b) = (slice32(name, &layer.0)?, slice32(name, &layer.1)?);
    Dense::from_torch(name, w, b, inputs, elu, precision).py_err()
}

/// Chains layers given as torch stores them, each reading the previous one's outputs.
fn chain(
    name: &str,
    layers: &[Layer<'_>],
    mut inputs: usize,
    precision: Precision,
) -> PyResult<Vec<Dense>> {
    layers
        .iter()
        .enumerate()
        .map(|(k, layer)| {
            let d = dense(&format!("{name}[{k}]"), layer, inputs, true, precision)?;
            inputs = d.outputs();
            Ok(d)
        })
        .collect()
}

/// The trained network with its weights packed for one-window evaluation; see
/// `pinkp_kin::network` and `pinkp.runtime.network`.
#[pyclass(name = "Network", module = "pinkp._pinkp_kin", frozen)]
pub(super) struct PyNetwork {
    inner: Network,
}

#[pymethods]
impl PyNetwork {
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (window, imus, joints, horizon, use_buffer, clip, ood_k, standardize, inputs, trunk, parts, precision="float32", gate=None, residual=true))]
    fn new(
        window: usize,
        imus: usize,
        joints: usize,
        horizon: usize,
        use_buffer: bool,
        clip: f32,
        ood_k: f32,
        standardize: Vec<Layer<'_>>,
        inputs: Vec<Layer<'_>>,
        trunk: Vec<Layer<'_>>,
        parts: Vec<(Layer<'_>, Layer<'_>, Vec<usize>)>,
        precision: &str,
        gate: Option<Layer<'_>>,
        residual: bool,
    ) -> PyResult<Self> {
        let precision = match precision {
            "float32" => Precision::F32,
            "float16" => Precision::F16,
            "int8" => Precision::I8,
            other => {
                return Err(KinError::InvalidValue {
                    name: "precision",
                    at: String::new(),
                    reason: format!("must be float32, float16 or int8, got {other:?}"),
                })
                .py_err()
            }
        };
        let stats: Vec<Standardize> = standardize
            .iter()
            .map(|(mean, std)| {
                Ok(Standardize {
                    mean: slice32("mean", mean)?.to_vec(),
                    std: slice32("std", std)?.to_vec(),
                })
            })
            .collect::<PyResult<_>>()?;
        let stats: [Standardize; 4] = stats
            .try_into()
            .map_err(|_| KinError::InvalidArguments {
                message: "standardize needs 4 (mean, std) pairs".into(),
            })
            .py_err()?;
        let widths = [
            window * imus * 3,
            window * imus * 9,
            window.saturating_sub(1) * joints,
            window.saturating_sub(1) * joints,
        ];
        let inputs = inputs
            .iter()
            .zip(widths)
            .enumerate()
            .map(|(k, (layer, width))| {
                dense(&format!("inputs[{k}]"), layer, width, true, precision)
            })
            .collect::<PyResult<Vec<_>>>()?;
        let features = inputs.iter().map(Dense::outputs).sum();
        let trunk = chain("trunk", &trunk, features, precision)?;
        let width = trunk.last().map_or(features, Dense::outputs);
        let parts = parts
            .iter()
            .enumerate()
            .map(|(k, (block, head, joints))| {
                let block = dense(&format!("parts[{k}].block"), block, width, true, precision)?;
                let head = dense(
                    &format!("parts[{k}].head"),
                    head,
                    block.outputs(),
                    false,
                    precision,
                )?;
                Ok(Part {
                    block,
                    head,
                    joints: joints.clone(),
                })
            })
            .collect::<PyResult<Vec<_>>>()?;
        let gate = gate
            .map(|layer| dense("gate", &layer, width, false, precision))
            .transpose()?;
        let inner = Network {
            window,
            imus,
            joints,
            horizon,
            use_buffer,
            residual,
            clip,
            ood_k,
            standardize: stats,
            inputs,
            trunk,
            parts,
            gate,
        };
        inner.validate().py_err()?;
        Ok(PyNetwork { inner })
    }

    /// `(s, sdot, ood)`, s and ṡ horizon x n flat, of one window (flat float64 arrays).
    fn forward<'py>(
        &self,
        py: Python<'py>,
        acc: Array<'py>,
        ori: Array<'py>,
        s_buffer: Array<'py>,
        sdot_buffer: Array<'py>,
    ) -> PyResult<(Vector<'py>, Vector<'py>, f32)> {
        let net = &self.inner;
        let window = [
            slice("acc", &acc)?,
            slice("ori", &ori)?,
            slice("s_buffer", &s_buffer)?,
            slice("sdot_buffer", &sdot_buffer)?,
        ];
        let mut s = vec![0.0; net.horizon * net.joints];
        let mut sdot = s.clone();
        let ood = py
            .detach(|| net.predict(&mut net.workspace(), window, &mut s, &mut sdot))
            .py_err()?;
        Ok((out(py, s), out(py, sdot), ood))
    }
}

/// The state of one run-time stream; driven by `pinkp.runtime.Stream`.
#[pyclass(name = "StreamCore", module = "pinkp._pinkp_kin")]
pub(super) struct PyStream {
    model: Model,
    inner: Stream,
}

#[pymethods]
impl PyStream {
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (model, network, window, imus, joints, horizon, refine=None, clik_dt=None, still=None))]
    fn new(
        model: PyRef<'_, PyModel>,
        network: Option<PyRef<'_, PyNetwork>>,
        window: usize,
        imus: usize,
        joints: usize,
        horizon: usize,
        refine: Option<RefineSpec>,
        clik_dt: Option<f64>,
        still: Option<StillSpec>,
    ) -> PyResult<Self> {
        let model = model.inner.clone();
        let refiner = match refine {
            Some(spec) => {
                let (frames, options) = spec.resolve(&model)?;
                Some(Refiner::new(&model, &frames, options).py_err()?)
            }
            None => None,
        };
        let network = network.map(|n| n.inner.clone());
        let mut inner = Stream::new(network, refiner, window, imus, joints, horizon).py_err()?;
        inner.set_buffer_source(buffer_source(clik_dt)).py_err()?;
        inner.set_still_gate(still.map(StillGate::from)).py_err()?;
        Ok(PyStream { model, inner })
    }

    fn reset(&mut self, s: Array<'_>, sdot: Array<'_>) -> PyResult<()> {
        self.inner
            .reset(slice("s", &s)?, slice("sdot", &sdot)?)
            .py_err()
    }

    fn push_imu(&mut self, acc: Array<'_>, ori: Array<'_>) -> PyResult<()> {
        self.inner
            .push_imu(slice("acc", &acc)?, slice("ori", &ori)?)
            .py_err()
    }

    /// The network inputs `(acc, ori, s_buffer, sdot_buffer)`, flat, oldest first.
    fn window<'py>(&self, py: Python<'py>) -> Vec<Bound<'py, PyArray1<f64>>> {
        self.inner
            .window()
            .iter()
            .map(|w| out(py, w.to_vec()))
            .collect()
    }

    /// One step: `(s, sdot, (kind, reason), ood)`, horizon x n flat, kind `Predicted`,
    /// `Solved` or `Fallback` (reason: Clarabel's status), ood as `Stream::ood`. The measurement (all four arrays)
    /// is optional; `imu` (acc, ori) is pushed first when given.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (prediction=None, base_pose=None, base_twist=None, link_velocity=None, mask=None, imu=None, link_rotation=None, rotation_mask=None))]
    fn advance<'py>(
        &mut self,
        py: Python<'py>,
        prediction: Option<(Array<'py>, Array<'py>)>,
        base_pose: Option<Array<'py>>,
        base_twist: Option<Array<'py>>,
        link_velocity: Option<Array<'py>>,
        mask: Option<Array<'py>>,
        imu: Option<(Array<'py>, Array<'py>)>,
        link_rotation: Option<Array<'py>>,
        rotation_mask: Option<Array<'py>>,
    ) -> Step<'py> {
        let prediction = match &prediction {
            Some((s, sdot)) => Some((slice("prediction s", s)?, slice("prediction sdot", sdot)?)),
            None => None,
        };
        let (rotation, rotation_mask) = optional_rotation(&link_rotation, &rotation_mask)?;
        let measurement = match (&base_pose, &base_twist, &link_velocity, &mask) {
            (Some(p), Some(v), Some(t), Some(m)) => Some(Measurement {
                base_pose: parse_base_pose(slice("base_pose", p)?)?,
                base_twist: slice("base_twist", v)?,
                links: LinkMeasurement {
                    twist: slice("link_velocity", t)?,
                    mask: slice("mask", m)?,
                    rotation,
                    rotation_mask,
                },
            }),
            (None, None, None, None) => None,
            _ => {
                return Err(KinError::InvalidArguments {
                    message: "base_pose, base_twist, link_velocity and mask go together".into(),
                })
                .py_err()
            }
        };
        let imu = match &imu {
            Some((acc, ori)) => Some((slice("acc", acc)?, slice("ori", ori)?)),
            None => None,
        };
        let (model, inner) = (&self.model, &mut self.inner);
        let status = py
            .detach(|| {
                if let Some((acc, ori)) = imu {
                    inner.push_imu(acc, ori)?;
                }
                inner.advance(model, prediction, measurement.as_ref())
            })
            .py_err()?;
        let (s, sdot) = self.inner.prediction();
        let (s, sdot) = (out(py, s.to_vec()), out(py, sdot.to_vec()));
        Ok((s, sdot, step_status(status), self.inner.ood()))
    }

    fn bridge(&mut self, missing: usize) -> PyResult<()> {
        self.inner.bridge(missing).py_err()
    }
}

/// Closed-loop runs of whole sequences (see `pinkp_kin::stream::closed_loop`): per sequence
/// `(s, sdot, fallbacks)` at the kept 0-based steps, flat `(T - M + 1) x keep x n`. Each
/// sequence is `(acc, ori, s_start, sdot_start, base_pose, base_twist, link_velocity, mask,
/// link_rotation, rotation_mask)` (the last six empty without refinement, the last two
/// without measured rotations). `clik_dt`: the buffer is CLIK's (see `BufferSource::Clik`).
#[pyfunction]
#[pyo3(signature = (model, network, sequences, keep, refine=None, clik_dt=None, still=None))]
#[allow(clippy::too_many_arguments)]
pub(super) fn closed_loop_sequences<'py>(
    py: Python<'py>,
    model: PyRef<'py, PyModel>,
    network: PyRef<'py, PyNetwork>,
    sequences: Vec<[Array<'py>; 10]>,
    keep: Vec<usize>,
    refine: Option<RefineSpec>,
    clik_dt: Option<f64>,
    still: Option<StillSpec>,
) -> PyResult<Vec<(Vector<'py>, Vector<'py>, usize)>> {
    let still = still.map(StillGate::from);
    let model = &model.inner;
    let setup = refine.map(|spec| spec.resolve(model)).transpose()?;
    const NAMES: [&str; 10] = [
        "acc",
        "ori",
        "s_start",
        "sdot_start",
        "base_pose",
        "base_twist",
        "link_velocity",
        "mask",
        "link_rotation",
        "rotation_mask",
    ];
    let views = sequences
        .iter()
        .map(|arrays| {
            let mut v = [&[][..]; 10];
            for (k, a) in arrays.iter().enumerate() {
                v[k] = slice(NAMES[k], a)?;
            }
            Ok(Sequence {
                acc: v[0],
                ori: v[1],
                s_start: v[2],
                sdot_start: v[3],
                base_pose: v[4],
                base_twist: v[5],
                links: LinkMeasurement {
                    twist: v[6],
                    mask: v[7],
                    rotation: v[8],
                    rotation_mask: v[9],
                },
            })
        })
        .collect::<PyResult<Vec<_>>>()?;
    let net = &network.inner;
    let refine = setup.as_ref().map(|(f, o)| (f.as_slice(), o));
    let results = py
        .detach(|| {
            let source = buffer_source(clik_dt);
            closed_loop(model, net, refine, source, still.as_ref(), &views, &keep)
        })
        .py_err()?;
    Ok(results
        .into_iter()
        .map(|run| (out(py, run.s), out(py, run.sdot), run.fallbacks))
        .collect())
}
