//! `cawm-export inspect FILE`: what a weight file holds, and whether the core accepts it.

use std::fmt::Write;

use cawm_core::weights::Weights;
use cawm_core::weights::header::Header;

use crate::ExportError;

/// One tensor entry as the file declares it.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorRow {
    /// Name.
    pub name: String,
    /// Dtype name (`F32`, `F16`, `I8`, ...).
    pub dtype: String,
    /// Shape.
    pub shape: Vec<u64>,
    /// Bytes of data (`end - start`).
    pub bytes: u64,
}

/// What [`inspect`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct Inspection {
    /// Bytes in the file.
    pub file_len: usize,
    /// Every `__metadata__` key and value (sorted by key).
    pub metadata: Vec<(String, String)>,
    /// Every tensor, in header order.
    pub tensors: Vec<TensorRow>,
    /// `Ok` with the architecture's decision-path parameter count when the core's loader
    /// accepts the file, else its error message.
    pub core: Result<usize, String>,
}

impl Inspection {
    /// Elements over all tensors.
    pub fn num_params(&self) -> u64 {
        self.tensors
            .iter()
            .map(|t| t.shape.iter().product::<u64>())
            .sum()
    }

    /// Whether the core's loader accepts the file.
    pub fn accepted(&self) -> bool {
        self.core.is_ok()
    }
}

/// Read `bytes` (the file `name`, for messages). A file that is not safetensors at all is an
/// error; one the core refuses is reported in [`Inspection::core`].
pub fn inspect(name: &str, bytes: &[u8]) -> Result<Inspection, ExportError> {
    let header = Header::parse(bytes)
        .map_err(|e| ExportError::file(name, format!("not a safetensors file: {e}")))?;
    let tensors = header
        .entries()
        .map(|t| TensorRow {
            name: t.name.to_string(),
            dtype: t.dtype.name().to_string(),
            shape: t.shape.dims().to_vec(),
            bytes: t.end.saturating_sub(t.start),
        })
        .collect();
    // The core's scanner has validated the JSON; serde lists the metadata keys.
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let json: serde_json::Value = cawm_trainer::strict_json::from_slice(&bytes[8..8 + n])
        .map_err(|e| ExportError::file(name, format!("header JSON: {e}")))?;
    let metadata = json
        .get("__metadata__")
        .and_then(|m| m.as_object())
        .map(|m| {
            m.iter()
                .map(|(k, v)| {
                    (
                        k.clone(),
                        v.as_str().unwrap_or("(not a string)").to_string(),
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    let core = Weights::from_bytes(bytes)
        .map(|w| w.arch().num_params(true))
        .map_err(|e| e.to_string());
    Ok(Inspection {
        file_len: bytes.len(),
        metadata,
        tensors,
        core,
    })
}

/// The inspection as text: metadata, one line per tensor, totals, the core's verdict.
pub fn format_inspection(name: &str, i: &Inspection) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{name}: {} bytes", i.file_len);
    let _ = writeln!(s, "metadata:");
    for (k, v) in &i.metadata {
        let _ = writeln!(s, "  {k} = {v}");
    }
    let width = i
        .tensors
        .iter()
        .map(|t| t.name.len())
        .max()
        .unwrap_or(4)
        .max(4);
    let _ = writeln!(s, "tensors ({}):", i.tensors.len());
    let _ = writeln!(
        s,
        "  {:<width$} {:<5} {:<20} {:>10}",
        "name", "dtype", "shape", "bytes"
    );
    for t in &i.tensors {
        let _ = writeln!(
            s,
            "  {:<width$} {:<5} {:<20} {:>10}",
            t.name,
            t.dtype,
            format!("{:?}", t.shape),
            t.bytes
        );
    }
    let data: u64 = i.tensors.iter().map(|t| t.bytes).sum();
    let _ = writeln!(
        s,
        "parameters: {} in all ({} bytes of tensor data)",
        i.num_params(),
        data
    );
    match &i.core {
        Ok(decision) => {
            let _ = writeln!(
                s,
                "core: accepted ({decision} parameters on the decision path)"
            );
        }
        Err(e) => {
            let _ = writeln!(s, "core: REFUSED: {e}");
        }
    }
    s
}
