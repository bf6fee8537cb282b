//! The one mapping of [`KinError`] to the exceptions of `pinkp.errors` (defined in Python, where
//! multiple inheritance from ValueError / KeyError / FileNotFoundError is natural). Every
//! exception the extension raises is built here.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::error::KinError;

/// The `pinkp.errors` class of each error. The match lists every variant, so that a new one
/// gets its class chosen here.
fn class_of(err: &KinError) -> &'static str {
    match err {
        KinError::FileNotFound { .. } => "UrdfFileNotFoundError",
        KinError::Io { .. } => "UrdfReadError",
        KinError::UnknownJoint { .. } | KinError::UnknownFrame { .. } => "UnknownNameError",
        KinError::Shape { .. }
        | KinError::NonFinite { .. }
        | KinError::InvalidBasePose { .. }
        | KinError::NotContiguous { .. }
        | KinError::InvalidArguments { .. }
        | KinError::InvalidValue { .. } => "InputError",
        KinError::NotUtf8 { .. }
        | KinError::Xml { .. }
        | KinError::Urdf { .. }
        | KinError::NoRoot
        | KinError::MultipleRoots { .. }
        | KinError::Cycle { .. }
        | KinError::JointUnknownLink { .. }
        | KinError::TwoParents { .. }
        | KinError::SensorUnknownLink { .. }
        | KinError::Duplicate { .. }
        | KinError::UnsupportedJoint { .. }
        | KinError::InvalidAxis { .. }
        | KinError::InvalidOrigin { .. }
        | KinError::InvalidLimit { .. }
        | KinError::FixedJointSelected { .. }
        | KinError::DuplicateSelection { .. } => "UrdfError",
    }
}

/// The `pinkp.errors` exception of `err`, with its message; a plain `ValueError` only if
/// `pinkp.errors` cannot be imported.
pub(super) fn to_py_err(err: KinError) -> PyErr {
    let class = class_of(&err);
    let message = err.to_string();
    Python::attach(|py| {
        match py
            .import("pinkp.errors")
            .and_then(|m| m.getattr(class))
            .and_then(|cls| cls.call1((message.clone(),)))
        {
            Ok(instance) => PyErr::from_value(instance),
            Err(_) => PyValueError::new_err(message),
        }
    })
}
