//! Safetensors bytes, written deterministically.
//!
//! Layout (the format every safetensors reader accepts): 8 bytes little-endian header length
//! `N`, `N` bytes of JSON padded with spaces to a multiple of 8, then the tensors' bytes back to
//! back in the order given (no holes). The JSON holds `__metadata__` first (keys in the order
//! given), then one entry per tensor in the same order: `{"dtype", "shape", "data_offsets"}`.
//! The same tensors and metadata always give the same bytes.

use cawm_core::weights::DType;

use crate::NamedTensor;

/// One tensor as stored: name, dtype, shape and little-endian bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct StoredTensor {
    /// The name in the file.
    pub name: String,
    /// Element type.
    pub dtype: DType,
    /// Shape.
    pub shape: Vec<usize>,
    /// Row-major little-endian bytes, `elements * dtype.size()` of them.
    pub data: Vec<u8>,
}

impl StoredTensor {
    /// `t` stored as `F32`.
    pub fn f32(t: &NamedTensor) -> StoredTensor {
        StoredTensor {
            name: t.name.clone(),
            dtype: DType::F32,
            shape: t.shape.clone(),
            data: t.values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }

    /// `t` stored as `F16` (round to nearest even).
    pub fn f16(t: &NamedTensor) -> StoredTensor {
        StoredTensor {
            name: t.name.clone(),
            dtype: DType::F16,
            shape: t.shape.clone(),
            data: t
                .values
                .iter()
                .flat_map(|&v| half::f16::from_f32(v).to_bits().to_le_bytes())
                .collect(),
        }
    }
}

/// The safetensors file of `tensors` (in this order) with `metadata` (in this order).
///
/// # Panics
///
/// When a tensor's byte length is not its element count times its dtype size (a bug in the
/// caller, never input-dependent).
pub fn encode(tensors: &[StoredTensor], metadata: &[(String, String)]) -> Vec<u8> {
    let json_str = |s: &str| serde_json::to_string(s).expect("a string serializes");
    let mut json = String::from("{");
    if !metadata.is_empty() {
        json.push_str("\"__metadata__\":{");
        let pairs: Vec<String> = metadata
            .iter()
            .map(|(k, v)| format!("{}:{}", json_str(k), json_str(v)))
            .collect();
        json.push_str(&pairs.join(","));
        json.push('}');
    }
    let mut offset = 0usize;
    for t in tensors {
        let elements: usize = t.shape.iter().product();
        assert_eq!(t.data.len(), elements * t.dtype.size(), "tensor {}", t.name);
        let shape: Vec<String> = t.shape.iter().map(|d| d.to_string()).collect();
        if json.len() > 1 {
            json.push(',');
        }
        json.push_str(&format!(
            "{}:{{\"dtype\":\"{}\",\"shape\":[{}],\"data_offsets\":[{},{}]}}",
            json_str(&t.name),
            t.dtype.name(),
            shape.join(","),
            offset,
            offset + t.data.len()
        ));
        offset += t.data.len();
    }
    json.push('}');
    while json.len() % 8 != 0 {
        json.push(' ');
    }
    let mut out = Vec::with_capacity(8 + json.len() + offset);
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(json.as_bytes());
    for t in tensors {
        out.extend_from_slice(&t.data);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tensor(name: &str, values: &[f32]) -> NamedTensor {
        NamedTensor {
            name: name.into(),
            shape: vec![values.len()],
            values: values.to_vec(),
        }
    }

    #[test]
    fn the_reference_reader_reads_back_names_shapes_values_and_metadata() {
        let a = StoredTensor::f32(&tensor("a.w", &[1.0, -2.5, 3.25]));
        let b = StoredTensor::f16(&tensor("b", &[0.5, 65504.0]));
        let meta = vec![("k".to_string(), "v \"quoted\"".to_string())];
        let bytes = encode(&[a, b], &meta);
        let (n, m) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        assert_eq!(n % 8, 0);
        assert_eq!(m.metadata().as_ref().unwrap()["k"], "v \"quoted\"");
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let a = st.tensor("a.w").unwrap();
        assert_eq!(a.dtype(), safetensors::Dtype::F32);
        assert_eq!(a.shape(), [3]);
        assert_eq!(&a.data()[4..8], (-2.5f32).to_le_bytes());
        let b = st.tensor("b").unwrap();
        assert_eq!(b.dtype(), safetensors::Dtype::F16);
        assert_eq!(b.data(), [0x00, 0x38, 0xff, 0x7b]);
    }

    #[test]
    fn the_same_tensors_give_the_same_bytes() {
        let t = [StoredTensor::f32(&tensor("x", &[1.0, 2.0]))];
        let meta = vec![("a".into(), "1".into()), ("b".into(), "2".into())];
        assert_eq!(encode(&t, &meta), encode(&t, &meta));
    }
}
