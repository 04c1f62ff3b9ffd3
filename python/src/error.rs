//! Errors across the boundary: every Rust error becomes a Python exception carrying the Rust
//! message; nothing panics into Python (inputs are validated before they reach the core).

use std::fmt::Display;

use pyo3::PyErr;
use pyo3::exceptions::{PyTypeError, PyValueError};

/// `ValueError(message)`: a value of the right type that the rules reject.
pub(crate) fn value_error(e: impl Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// `TypeError(message)`: an argument of the wrong type, dtype or shape.
pub(crate) fn type_error(e: impl Display) -> PyErr {
    PyTypeError::new_err(e.to_string())
}
