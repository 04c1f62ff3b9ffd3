//! numpy arguments: one observation `(84, 84, 3)` `uint8`, checked by dtype and shape with a
//! message that says what was expected.

use cawm_core::env::{OBS_CHANNELS, OBS_LEN, OBS_SIZE, Observation};
use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::error::type_error;

/// Copy a Python observation into `out`: a numpy `uint8` array of shape `(84, 84, 3)` (any
/// strides). Anything else is a `TypeError` naming what was given.
pub(crate) fn read_observation(obj: &Bound<'_, PyAny>, out: &mut Observation) -> PyResult<()> {
    let arr = obj.cast::<PyArrayDyn<u8>>().map_err(|_| {
        let what = match obj.getattr("dtype") {
            Ok(d) => format!("an array of dtype {d}"),
            Err(_) => format!("a {}", obj.get_type().name().map_or("?".into(), |n| n.to_string())),
        };
        type_error(format!(
            "observation must be a numpy uint8 array of shape ({OBS_SIZE}, {OBS_SIZE}, {OBS_CHANNELS}), got {what}"
        ))
    })?;
    if arr.shape() != [OBS_SIZE, OBS_SIZE, OBS_CHANNELS] {
        return Err(type_error(format!(
            "observation must have shape ({OBS_SIZE}, {OBS_SIZE}, {OBS_CHANNELS}), got {:?}",
            arr.shape()
        )));
    }
    let view = arr.readonly();
    match view.as_slice() {
        Ok(s) => out.copy_from_slice(&s[..OBS_LEN]),
        // Non-contiguous views: element by element, in C order.
        Err(_) => {
            for (o, v) in out.iter_mut().zip(view.as_array().iter()) {
                *o = *v;
            }
        }
    }
    Ok(())
}
