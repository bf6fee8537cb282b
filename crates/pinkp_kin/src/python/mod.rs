//! Python bindings (feature `python`), the extension module `pinkp._pinkp_kin`:
//! [`kinematics`] (the `Model` class, IK, the physics loss) and [`runtime`] (refiner, network,
//! stream), over [`conversions`] of arguments and results and [`errors`], the one mapping of
//! every [`crate::KinError`] to a `pinkp.errors` exception. Arrays are read in place and the GIL
//! is released while Rust works.

mod conversions;
mod errors;
mod kinematics;
mod runtime;

use pyo3::prelude::*;

use crate::refine::{DEFAULT_ROTATION_EPSILON, DEFAULT_TOLERANCE, ROTATION_SLACK_WEIGHT};

#[pymodule]
#[pyo3(name = "_pinkp_kin")]
fn pinkp_kin_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<kinematics::PyModel>()?;
    m.add_function(wrap_pyfunction!(kinematics::physics_loss, m)?)?;
    m.add("DEFAULT_TOLERANCE", DEFAULT_TOLERANCE)?;
    m.add("DEFAULT_ROTATION_EPSILON", DEFAULT_ROTATION_EPSILON)?;
    m.add("ROTATION_SLACK_WEIGHT", ROTATION_SLACK_WEIGHT)?;
    m.add_class::<runtime::PyStepKind>()?;
    m.add_class::<runtime::PyRefiner>()?;
    m.add_class::<runtime::PyNetwork>()?;
    m.add_class::<runtime::PyStream>()?;
    m.add_function(wrap_pyfunction!(runtime::refine_states, m)?)?;
    m.add_function(wrap_pyfunction!(runtime::closed_loop_sequences, m)?)?;
    m.add_function(wrap_pyfunction!(runtime::still_held, m)?)?;
    Ok(())
}
