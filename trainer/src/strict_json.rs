//! JSON read back strictly: a key given twice in any object is an error.
//!
//! serde_json keeps the last of two equal keys and Python's `json` does too, while a scanner
//! that stops at the first match keeps the first: one file, two readings. Every JSON file the
//! project reads (checkpoint state of old checkpoints, `final_eval.json`, summaries, weight-file
//! headers in `inspect`) goes through [`from_slice`], which refuses such a file instead.

use std::collections::HashSet;
use std::fmt;

use serde::de::{self, DeserializeOwned, Deserializer, MapAccess, SeqAccess, Visitor};

/// Parse `bytes` as `T`, refusing any object with a key given twice (`key ... given twice at
/// line L column C`).
pub fn from_slice<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, serde_json::Error> {
    check_unique_keys(bytes)?;
    serde_json::from_slice(bytes)
}

/// [`from_slice`] of text.
pub fn from_str<T: DeserializeOwned>(text: &str) -> Result<T, serde_json::Error> {
    from_slice(text.as_bytes())
}

/// Whether `bytes` is JSON whose objects each hold distinct keys (the error says which key,
/// and where).
pub fn check_unique_keys(bytes: &[u8]) -> Result<(), serde_json::Error> {
    let mut d = serde_json::Deserializer::from_slice(bytes);
    de::Deserialize::deserialize(&mut d).map(|Unique| ())?;
    d.end()
}

/// Any JSON value, walked only to check its objects' keys.
struct Unique;

impl<'de> de::Deserialize<'de> for Unique {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Unique, D::Error> {
        d.deserialize_any(UniqueVisitor)
    }
}

struct UniqueVisitor;

impl<'de> Visitor<'de> for UniqueVisitor {
    type Value = Unique;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("any JSON value")
    }
    fn visit_bool<E: de::Error>(self, _: bool) -> Result<Unique, E> {
        Ok(Unique)
    }
    fn visit_i64<E: de::Error>(self, _: i64) -> Result<Unique, E> {
        Ok(Unique)
    }
    fn visit_u64<E: de::Error>(self, _: u64) -> Result<Unique, E> {
        Ok(Unique)
    }
    fn visit_f64<E: de::Error>(self, _: f64) -> Result<Unique, E> {
        Ok(Unique)
    }
    fn visit_str<E: de::Error>(self, _: &str) -> Result<Unique, E> {
        Ok(Unique)
    }
    fn visit_unit<E: de::Error>(self) -> Result<Unique, E> {
        Ok(Unique)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Unique, A::Error> {
        while seq.next_element::<Unique>()?.is_some() {}
        Ok(Unique)
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Unique, A::Error> {
        let mut seen = HashSet::new();
        // Keys arrive decoded, so `"a"` and `"\u0061"` are one key, as for every reader.
        while let Some(key) = map.next_key::<String>()? {
            if !seen.insert(key.clone()) {
                return Err(de::Error::custom(format_args!(
                    "key `{}` given twice",
                    cawm_core::excerpt::excerpt(&key)
                )));
            }
            map.next_value::<Unique>()?;
        }
        Ok(Unique)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use serde_json::Value;

    #[test]
    fn a_key_given_twice_is_refused_at_any_depth_with_its_line() {
        assert!(from_str::<Value>(r#"{"a":1,"b":[{"c":2}]}"#).is_ok());
        let e = from_str::<Value>("{\"a\":1,\n\"a\":2}")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`a` given twice") && e.contains("line 2"), "{e}");
        let e = from_str::<Value>(r#"{"x":[{"task":3,"task":5}]}"#).unwrap_err();
        assert!(e.to_string().contains("`task` given twice"), "{e}");
        let e = from_str::<Value>(r#"{"a":1,"\u0061":2}"#).unwrap_err();
        assert!(e.to_string().contains("given twice"), "{e}");
        assert!(from_str::<Value>(r#"{"a":1} x"#).is_err());
    }

    proptest! {
        /// Any JSON value serde_json writes (its maps have distinct keys) reads back the same;
        /// the same object with one key repeated is refused.
        #[test]
        fn written_json_reads_back_and_a_repeated_key_does_not(
            keys in proptest::collection::btree_map("[a-d]{1,2}", 0u32..9, 1..6),
            dup in 0usize..6,
        ) {
            let text = serde_json::to_string(&keys).unwrap();
            let back: std::collections::BTreeMap<String, u32> = from_str(&text).unwrap();
            prop_assert_eq!(&back, &keys);
            let (k, _) = keys.iter().nth(dup % keys.len()).unwrap();
            let repeated = format!("{},\"{k}\":0}}", &text[..text.len() - 1]);
            prop_assert!(from_str::<Value>(&repeated).is_err(), "{}", repeated);
        }
    }
}
