//! Between Python arguments and the crate's inputs: numpy arrays read in place as slices (they
//! arrive C-contiguous; the Python wrappers convert and reshape), the state and target arrays of
//! a call, a single base pose, results as new numpy arrays, and [`IntoPy`], which turns the
//! crate's errors into `pinkp.errors` exceptions.

use numpy::{PyArray1, PyReadonlyArrayDyn, PyReadwriteArrayDyn};
use pyo3::prelude::*;

use super::errors::to_py_err;
use crate::batch::Inputs;
use crate::error::KinError;
use crate::ik::Targets;
use crate::pose::{check_homogeneous, Pose};

pub(super) type Array<'py> = PyReadonlyArrayDyn<'py, f64>;
pub(super) type ArrayMut<'py> = PyReadwriteArrayDyn<'py, f64>;
pub(super) type Array32<'py> = PyReadonlyArrayDyn<'py, f32>;

/// A crate result as a Python one, its error mapped by [`to_py_err`].
pub(super) trait IntoPy<T> {
    fn py_err(self) -> PyResult<T>;
}

impl<T> IntoPy<T> for Result<T, KinError> {
    fn py_err(self) -> PyResult<T> {
        self.map_err(to_py_err)
    }
}

fn not_contiguous(name: &str, dtype: &'static str) -> KinError {
    KinError::NotContiguous {
        name: name.to_owned(),
        dtype,
    }
}

pub(super) fn slice<'a>(name: &str, a: &'a Array<'_>) -> PyResult<&'a [f64]> {
    a.as_slice()
        .map_err(|_| not_contiguous(name, "float64"))
        .py_err()
}

pub(super) fn slice_mut<'a>(name: &str, a: &'a mut ArrayMut<'_>) -> PyResult<&'a mut [f64]> {
    a.as_slice_mut()
        .map_err(|_| not_contiguous(name, "float64"))
        .py_err()
}

pub(super) fn slice32<'a>(name: &str, a: &'a Array32<'_>) -> PyResult<&'a [f32]> {
    a.as_slice()
        .map_err(|_| not_contiguous(name, "float32"))
        .py_err()
}

pub(super) fn optional<'a>(name: &str, a: &'a Option<Array<'_>>) -> PyResult<Option<&'a [f64]>> {
    a.as_ref().map(|a| slice(name, a)).transpose()
}

pub(super) fn out<'py>(py: Python<'py>, v: Vec<f64>) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_vec(py, v)
}

/// The state arrays of a call as [`Inputs`]; velocity arrays may be absent.
pub(super) fn states<'a>(
    base_pose: &'a Array<'_>,
    s: &'a Array<'_>,
    velocities: Option<(&'a Array<'_>, &'a Array<'_>)>,
) -> PyResult<Inputs<'a>> {
    let mut inputs = Inputs {
        base_pose: slice("base_pose", base_pose)?,
        s: slice("s", s)?,
        ..Default::default()
    };
    if let Some((base_twist, sdot)) = velocities {
        inputs.base_twist = slice("base_twist", base_twist)?;
        inputs.sdot = slice("sdot", sdot)?;
    }
    Ok(inputs)
}

/// Target values and weights as [`Targets`]; both or neither must be given.
pub(super) fn targets<'a>(
    name: &str,
    values: &'a Option<Array<'_>>,
    weights: &'a Option<Array<'_>>,
) -> PyResult<Option<Targets<'a>>> {
    match (values, weights) {
        (None, _) => Ok(None),
        (Some(v), Some(w)) => Ok(Some(Targets {
            values: slice(name, v)?,
            weights: slice(&format!("{name} weights"), w)?,
        })),
        (Some(_), None) => Err(KinError::InvalidArguments {
            message: format!("{name} need their weights"),
        })
        .py_err(),
    }
}

/// One base pose: 16 numbers, a row-major rigid 4x4 transform.
pub(super) fn parse_base_pose(a: &[f64]) -> PyResult<Pose> {
    if a.len() != 16 {
        return Err(KinError::Shape {
            name: "base_pose",
            expected: 16,
            got: a.len(),
            detail: "4 x 4".into(),
        })
        .py_err();
    }
    check_homogeneous(a)
        .map_err(|reason| KinError::InvalidBasePose { state: 0, reason })
        .py_err()?;
    Ok(Pose::from_homogeneous(a))
}
