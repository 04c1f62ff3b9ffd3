//! The safetensors container: an 8-byte little-endian header length, a JSON header, the data.
//!
//! [`Header::parse`] checks the framing and the whole JSON syntax once; [`Header::entries`] then
//! walks the tensor entries again without allocating (a lookup is a linear scan of a few KiB).

use super::json::{JsonError, JsonErrorKind, MAX_METADATA, MAX_RANK, Scanner, same_string};
use super::{MAX_HEADER_LEN, WeightsError};
use core::fmt;

/// Element type of a stored tensor (safetensors' dtype names).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DType {
    /// IEEE binary32.
    F32,
    /// IEEE binary16.
    F16,
    /// bfloat16.
    BF16,
    /// IEEE binary64.
    F64,
    /// Signed 8-bit integer.
    I8,
    /// Unsigned 8-bit integer.
    U8,
    /// Signed 16-bit integer.
    I16,
    /// Signed 32-bit integer.
    I32,
    /// Signed 64-bit integer.
    I64,
    /// Any other dtype name.
    Other,
}

impl DType {
    fn from_name(name: &str) -> DType {
        match name {
            "F32" => DType::F32,
            "F16" => DType::F16,
            "BF16" => DType::BF16,
            "F64" => DType::F64,
            "I8" => DType::I8,
            "U8" => DType::U8,
            "I16" => DType::I16,
            "I32" => DType::I32,
            "I64" => DType::I64,
            _ => DType::Other,
        }
    }

    /// The name in a header (`F32`, `F16`, ...).
    pub const fn name(self) -> &'static str {
        match self {
            DType::F32 => "F32",
            DType::F16 => "F16",
            DType::BF16 => "BF16",
            DType::F64 => "F64",
            DType::I8 => "I8",
            DType::U8 => "U8",
            DType::I16 => "I16",
            DType::I32 => "I32",
            DType::I64 => "I64",
            DType::Other => "(unknown)",
        }
    }

    /// Bytes per element (0 for [`DType::Other`]).
    pub const fn size(self) -> usize {
        match self {
            DType::I8 | DType::U8 => 1,
            DType::F16 | DType::BF16 | DType::I16 => 2,
            DType::F32 | DType::I32 => 4,
            DType::F64 | DType::I64 => 8,
            DType::Other => 0,
        }
    }
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A shape as written in a header: up to [`MAX_RANK`] dimensions.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Shape {
    dims: [u64; MAX_RANK],
    rank: usize,
}

impl Shape {
    /// The shape with these dimensions (at most [`MAX_RANK`]; extra ones are dropped).
    pub fn new(dims: &[usize]) -> Shape {
        let mut s = Shape {
            dims: [0; MAX_RANK],
            rank: dims.len().min(MAX_RANK),
        };
        for (d, &v) in s.dims.iter_mut().zip(dims) {
            *d = v as u64;
        }
        s
    }

    /// The dimensions.
    pub fn dims(&self) -> &[u64] {
        &self.dims[..self.rank]
    }

    /// Number of elements, `None` on overflow.
    pub fn num_elements(&self) -> Option<u64> {
        self.dims().iter().try_fold(1u64, |n, &d| n.checked_mul(d))
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("[")?;
        for (i, d) in self.dims().iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "{d}")?;
        }
        f.write_str("]")
    }
}

impl fmt::Debug for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

/// One tensor entry of a header, as written (nothing checked beyond syntax).
#[derive(Clone, Copy, Debug)]
pub struct TensorInfo<'a> {
    /// The name, raw (escapes undecoded).
    pub name: &'a str,
    /// Element type.
    pub dtype: DType,
    /// Shape.
    pub shape: Shape,
    /// Start of the data, in bytes from the start of the data section.
    pub start: u64,
    /// End of the data (exclusive).
    pub end: u64,
}

/// A parsed header: the JSON text and the data section it describes.
#[derive(Clone, Copy, Debug)]
pub struct Header<'a> {
    json: &'a str,
    metadata: Option<&'a str>,
    data: &'a [u8],
    /// Offset of the data section in the file (8 + header length).
    data_start: usize,
}

impl<'a> Header<'a> {
    /// Check the framing and the JSON syntax of a whole file.
    pub fn parse(file: &'a [u8]) -> Result<Header<'a>, WeightsError> {
        let len_bytes: [u8; 8] =
            file.get(..8)
                .and_then(|b| b.try_into().ok())
                .ok_or(WeightsError::Truncated {
                    file_len: file.len(),
                })?;
        let header_len = u64::from_le_bytes(len_bytes);
        let too_long = WeightsError::HeaderLength {
            header_len,
            file_len: file.len(),
        };
        if header_len > MAX_HEADER_LEN as u64 {
            return Err(too_long);
        }
        // header_len fits in usize here (it is at most MAX_HEADER_LEN).
        let data_start = 8usize.checked_add(header_len as usize).ok_or(too_long)?;
        let json = file.get(8..data_start).ok_or(too_long)?;
        let json = core::str::from_utf8(json).map_err(|e| WeightsError::HeaderUtf8 {
            offset: e.valid_up_to(),
        })?;
        let data = file.get(data_start..).ok_or(too_long)?;
        let mut header = Header {
            json,
            metadata: None,
            data,
            data_start,
        };
        // One full pass checks the syntax; remember where the metadata object is.
        let mut entries = header.raw_entries();
        let mut metadata = None;
        while let Some(e) = entries.next() {
            if let RawEntry::Metadata(m) = e.map_err(WeightsError::Json)? {
                if metadata.is_some() {
                    return Err(WeightsError::Json(JsonError {
                        offset: entries.scanner.pos(),
                        kind: JsonErrorKind::DuplicateField,
                    }));
                }
                metadata = Some(m);
            }
        }
        header.metadata = metadata;
        Ok(header)
    }

    /// The data section (what `data_offsets` index).
    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    /// Offset of the data section in the file.
    pub fn data_start(&self) -> usize {
        self.data_start
    }

    /// The tensor entries, in header order.
    pub fn entries(&self) -> impl Iterator<Item = TensorInfo<'a>> + 'a {
        // The syntax was checked by `parse`, so no entry errors here.
        self.raw_entries().filter_map(|e| match e {
            Ok(RawEntry::Tensor(t)) => Some(t),
            _ => None,
        })
    }

    /// The value of a `__metadata__` key (matched after decoding escapes), raw; `None` when
    /// absent. Keys are unique (checked by [`Header::parse`]).
    pub fn metadata(&self, key: &str) -> Option<&'a str> {
        let mut sc = Scanner::new(self.metadata?);
        let mut found = None;
        for_each_pair(&mut sc, |k, v, _| {
            if found.is_none() && same_string(k, key) {
                found = Some(v);
            }
            Ok(())
        })
        .ok()?;
        found
    }

    /// Whether the header has a `__metadata__` object.
    pub fn has_metadata(&self) -> bool {
        self.metadata.is_some()
    }

    fn raw_entries(&self) -> RawEntries<'a> {
        RawEntries {
            scanner: Scanner::new(self.json),
            state: State::Start,
        }
    }
}

/// `{"k": "v", ...}` with string values, each pair given to `f` with the key's offset; at most
/// [`MAX_METADATA`].
fn for_each_pair<'a>(
    sc: &mut Scanner<'a>,
    mut f: impl FnMut(&'a str, &'a str, usize) -> Result<(), JsonError>,
) -> Result<(), JsonError> {
    sc.expect(b'{')?;
    if sc.eat(b'}')? {
        return Ok(());
    }
    let mut n = 0;
    loop {
        sc.skip_ws();
        let key_at = sc.pos();
        let k = sc.string()?;
        sc.expect(b':')?;
        if sc.peek()? != b'"' {
            return Err(sc.error(JsonErrorKind::UnexpectedValue));
        }
        let v = sc.string()?;
        n += 1;
        if n > MAX_METADATA {
            return Err(sc.error(JsonErrorKind::TooManyMetadata));
        }
        f(k, v, key_at)?;
        if !sc.comma_or(b'}')? {
            return Ok(());
        }
    }
}

enum RawEntry<'a> {
    Metadata(&'a str),
    Tensor(TensorInfo<'a>),
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum State {
    Start,
    Next,
    Done,
}

struct RawEntries<'a> {
    scanner: Scanner<'a>,
    state: State,
}

impl<'a> RawEntries<'a> {
    fn step(&mut self) -> Result<Option<RawEntry<'a>>, JsonError> {
        let sc = &mut self.scanner;
        match self.state {
            State::Done => return Ok(None),
            State::Start => {
                sc.expect(b'{')?;
                if sc.eat(b'}')? {
                    sc.end()?;
                    return Ok(None);
                }
            }
            State::Next => {
                if !sc.comma_or(b'}')? {
                    sc.end()?;
                    return Ok(None);
                }
            }
        }
        self.state = State::Next;
        let name = sc.string()?;
        sc.expect(b':')?;
        if name == "__metadata__" {
            let start = sc.pos();
            // A key given twice is read as its first value by one reader and its last by another
            // (serde_json, Python's safetensors): refused, so every reader sees one file.
            let mut keys = [""; MAX_METADATA];
            let mut n = 0;
            for_each_pair(sc, |k, _, at| {
                if keys[..n].iter().any(|p| same_string(p, k)) {
                    return Err(JsonError {
                        offset: at,
                        kind: JsonErrorKind::DuplicateField,
                    });
                }
                // `for_each_pair` stops before the (MAX_METADATA + 1)-th pair.
                if let Some(slot) = keys.get_mut(n) {
                    *slot = k;
                    n += 1;
                }
                Ok(())
            })?;
            // `start` and the position after `}` are ASCII boundaries of the text.
            return Ok(Some(RawEntry::Metadata(
                sc.since(start)
                    .ok_or(sc.error(JsonErrorKind::UnexpectedEnd))?,
            )));
        }
        tensor_entry(sc, name).map(|t| Some(RawEntry::Tensor(t)))
    }
}

fn tensor_entry<'a>(sc: &mut Scanner<'a>, name: &'a str) -> Result<TensorInfo<'a>, JsonError> {
    sc.expect(b'{')?;
    let (mut dtype, mut shape, mut offsets) = (None, None, None);
    if sc.peek()? != b'}' {
        loop {
            let key_at = sc.pos();
            let key = sc.string()?;
            sc.expect(b':')?;
            let dup = JsonError {
                offset: key_at,
                kind: JsonErrorKind::DuplicateField,
            };
            match key {
                "dtype" => {
                    let d = DType::from_name(sc.string()?);
                    if dtype.replace(d).is_some() {
                        return Err(dup);
                    }
                }
                "shape" => {
                    let mut dims = [0u64; MAX_RANK];
                    let rank = sc.uint_array(&mut dims, JsonErrorKind::TooManyDims)?;
                    if shape.replace(Shape { dims, rank }).is_some() {
                        return Err(dup);
                    }
                }
                "data_offsets" => {
                    let mut two = [0u64; 2];
                    let at = sc.pos();
                    let n = sc.uint_array(&mut two, JsonErrorKind::BadOffsets)?;
                    if n != 2 {
                        return Err(JsonError {
                            offset: at,
                            kind: JsonErrorKind::BadOffsets,
                        });
                    }
                    if offsets.replace((two[0], two[1])).is_some() {
                        return Err(dup);
                    }
                }
                _ => {
                    return Err(JsonError {
                        offset: key_at,
                        kind: JsonErrorKind::UnknownField,
                    });
                }
            }
            if !sc.comma_or(b'}')? {
                break;
            }
        }
    } else {
        sc.expect(b'}')?;
    }
    match (dtype, shape, offsets) {
        (Some(dtype), Some(shape), Some((start, end))) => Ok(TensorInfo {
            name,
            dtype,
            shape,
            start,
            end,
        }),
        _ => Err(sc.error(JsonErrorKind::MissingField)),
    }
}

impl<'a> Iterator for RawEntries<'a> {
    type Item = Result<RawEntry<'a>, JsonError>;

    fn next(&mut self) -> Option<Self::Item> {
        match self.step() {
            Ok(Some(e)) => Some(Ok(e)),
            Ok(None) => {
                self.state = State::Done;
                None
            }
            Err(e) => {
                self.state = State::Done;
                Some(Err(e))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Metadata keys written plainly or with an escaped first letter: the header parses
        /// exactly when no two keys decode to the same text.
        #[test]
        fn metadata_keys_given_twice_in_any_spelling_are_refused(
            keys in proptest::collection::vec(("[a-c]{1,3}", any::<bool>()), 1..6)
        ) {
            let mut json = std::string::String::from(r#"{"__metadata__":{"#);
            for (i, (k, escaped)) in keys.iter().enumerate() {
                if i > 0 {
                    json.push(',');
                }
                let spelled = if *escaped {
                    std::format!("\\u{:04x}{}", u32::from(k.as_bytes()[0]), &k[1..])
                } else {
                    k.clone()
                };
                json.push_str(&std::format!(r#""{spelled}":"v{i}""#));
            }
            json.push_str("}}");
            let distinct = keys
                .iter()
                .enumerate()
                .all(|(i, (k, _))| keys[..i].iter().all(|(p, _)| p != k));
            let f = file(&json);
            match Header::parse(&f[..8 + json.len()]) {
                Ok(h) => {
                    prop_assert!(distinct, "{json}");
                    for (i, (k, _)) in keys.iter().enumerate() {
                        let want = std::format!("v{i}");
                        prop_assert_eq!(h.metadata(k), Some(want.as_str()));
                    }
                }
                Err(WeightsError::Json(e)) => {
                    prop_assert!(!distinct, "{json}");
                    prop_assert_eq!(e.kind, JsonErrorKind::DuplicateField);
                }
                Err(other) => prop_assert!(false, "{json}: {other:?}"),
            }
        }
    }

    fn file(json: &str) -> [u8; 512] {
        let mut f = [0u8; 512];
        f[..8].copy_from_slice(&(json.len() as u64).to_le_bytes());
        f[8..8 + json.len()].copy_from_slice(json.as_bytes());
        f
    }

    #[test]
    fn entries_and_metadata_are_found_in_any_order() {
        let json = r#"{"a":{"shape":[2,3],"dtype":"F32","data_offsets":[0,24]},
            "__metadata__":{"preset":"tiny","x":"y"},"b":{"dtype":"F16","shape":[],"data_offsets":[24,26]}}  "#;
        let f = file(json);
        let h = Header::parse(&f[..8 + json.len() + 26]).unwrap();
        assert_eq!(h.metadata("preset"), Some("tiny"));
        assert_eq!(h.metadata("nope"), None);
        assert_eq!(h.metadata("x"), Some("y"));
        let mut it = h.entries();
        let a = it.next().unwrap();
        assert_eq!(
            (a.name, a.dtype, a.shape.dims(), a.end),
            ("a", DType::F32, &[2u64, 3][..], 24)
        );
        let b = it.next().unwrap();
        assert_eq!(
            (b.name, b.dtype, b.shape.num_elements()),
            ("b", DType::F16, Some(1))
        );
        assert!(it.next().is_none());
    }

    #[test]
    fn syntax_errors_carry_their_offset() {
        for (json, kind) in [
            (r#"{"a":{"dtype":"F32"}}"#, JsonErrorKind::MissingField),
            (
                r#"{"a":{"dtype":"F32","dtype":"F32"}}"#,
                JsonErrorKind::DuplicateField,
            ),
            (r#"{"a":{"bogus":1}}"#, JsonErrorKind::UnknownField),
            (
                r#"{"a":{"data_offsets":[1,2,3]}}"#,
                JsonErrorKind::BadOffsets,
            ),
            (
                r#"{"a":{"shape":[1,1,1,1,1,1,1,1,1]}}"#,
                JsonErrorKind::TooManyDims,
            ),
            (
                r#"{"__metadata__":{"k":1}}"#,
                JsonErrorKind::UnexpectedValue,
            ),
            (
                r#"{"__metadata__":{},"__metadata__":{}}"#,
                JsonErrorKind::DuplicateField,
            ),
            (
                r#"{"__metadata__":{"precision":"f32","precision":"q8"}}"#,
                JsonErrorKind::DuplicateField,
            ),
            (
                r#"{"__metadata__":{"format_version":"1","\u0066ormat_version":"2"}}"#,
                JsonErrorKind::DuplicateField,
            ),
            (r#"{} x"#, JsonErrorKind::TrailingData),
            (r#"{"a":{"shape":[1,"#, JsonErrorKind::UnexpectedEnd),
        ] {
            let f = file(json);
            match Header::parse(&f[..8 + json.len()]) {
                Err(WeightsError::Json(e)) => assert_eq!(e.kind, kind, "{json}"),
                other => panic!("{json}: {other:?}"),
            }
        }
    }
}
