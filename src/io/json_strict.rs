//! JSON parsing that refuses a key given twice in one object: serde_json's `Value` keeps the last value silently,
//! so `{"1": {…}, "1": {…}}` would lose an entry without a word. Takes JSON bytes and the file they came from;
//! gives the same [`Value`] serde_json would, or an [`Error::Parse`] naming the file, the position and the key
//! path (`duplicate key "diameter" in "1"`). serde_json's nesting limit (128) still applies. Any reader that
//! builds a `Value` can use [`parse_json_strict`] instead of `serde_json::from_slice`.

use crate::{Error, Result};
use serde::de::{DeserializeSeed, Deserializer, Error as _, MapAccess, SeqAccess, Visitor};
use serde_json::{Map, Value};
use std::fmt;
use std::path::Path;

/// Parses `bytes` as one JSON value, rejecting duplicate keys at any depth; `path` names the file in errors (the
/// field is `JSON line L, column C`, the message says which key, where).
pub(crate) fn parse_json_strict(path: &Path, bytes: &[u8]) -> Result<Value> {
    let located = |e: serde_json::Error| {
        Error::parse(path, format!("JSON line {}, column {}", e.line(), e.column()), e.to_string())
    };
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value = Strict { at: None }.deserialize(&mut de).map_err(located)?;
    de.end().map_err(located)?;
    Ok(value)
}

/// Where a value sits: a key of an object or an index of a list, below its parent.
enum Crumb<'a> {
    Key(&'a str, Option<&'a Crumb<'a>>),
    Index(usize, Option<&'a Crumb<'a>>),
}

impl fmt::Display for Crumb<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (parent, here) = match self {
            Crumb::Key(k, p) => (p, format!("\"{k}\"")),
            Crumb::Index(i, p) => (p, format!("[{i}]")),
        };
        match parent {
            Some(p) => write!(f, "{p}.{here}"),
            None => write!(f, "{here}"),
        }
    }
}

/// The seed that deserialises one value at `at` (None: the top level).
struct Strict<'a> {
    at: Option<&'a Crumb<'a>>,
}

impl<'de> DeserializeSeed<'de> for Strict<'_> {
    type Value = Value;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> std::result::Result<Value, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Strict<'_> {
    type Value = Value;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a JSON value")
    }
    fn visit_bool<E>(self, v: bool) -> std::result::Result<Value, E> {
        Ok(Value::Bool(v))
    }
    fn visit_i64<E>(self, v: i64) -> std::result::Result<Value, E> {
        Ok(Value::from(v))
    }
    fn visit_u64<E>(self, v: u64) -> std::result::Result<Value, E> {
        Ok(Value::from(v))
    }
    fn visit_f64<E>(self, v: f64) -> std::result::Result<Value, E> {
        // serde_json only yields finite numbers; a non-finite one would become null, as in serde_json.
        Ok(Value::from(v))
    }
    fn visit_str<E>(self, v: &str) -> std::result::Result<Value, E> {
        Ok(Value::String(v.to_owned()))
    }
    fn visit_string<E>(self, v: String) -> std::result::Result<Value, E> {
        Ok(Value::String(v))
    }
    fn visit_unit<E>(self) -> std::result::Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_none<E>(self) -> std::result::Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<Value, A::Error> {
        let mut out = Vec::new();
        loop {
            let crumb = Crumb::Index(out.len(), self.at);
            match seq.next_element_seed(Strict { at: Some(&crumb) })? {
                Some(v) => out.push(v),
                None => return Ok(Value::Array(out)),
            }
        }
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<Value, A::Error> {
        let mut out = Map::new();
        while let Some(key) = map.next_key::<String>()? {
            if out.contains_key(&key) {
                let place = match self.at {
                    Some(at) => format!("in {at}"),
                    None => "at the top level".to_string(),
                };
                return Err(A::Error::custom(format!("duplicate key \"{key}\" {place}")));
            }
            let value = {
                let crumb = Crumb::Key(&key, self.at);
                map.next_value_seed(Strict { at: Some(&crumb) })?
            };
            out.insert(key, value);
        }
        Ok(Value::Object(out))
    }
}

#[cfg(test)]
mod tests {
    use super::parse_json_strict;
    use std::path::Path;

    #[test]
    fn same_value_as_serde_json_and_duplicates_named() {
        let p = Path::new("x.json");
        let text = r#"{"a": [1, -2, 3.5, 1e300, "s", null, true, {"b": {}}], "c": 18446744073709551615}"#;
        let v = parse_json_strict(p, text.as_bytes()).expect("valid");
        assert_eq!(v, serde_json::from_str::<serde_json::Value>(text).expect("serde_json"));
        let e = parse_json_strict(p, br#"{"1": {}, "1": {}}"#).expect_err("duplicate").to_string();
        assert!(e.contains("x.json") && e.contains("duplicate key \"1\" at the top level"), "{e}");
        let e = parse_json_strict(p, br#"{"1": {"a": [{"k": 1, "k": 2}]}}"#).expect_err("nested").to_string();
        assert!(e.contains("duplicate key \"k\" in \"1\".\"a\".[0]"), "{e}");
        assert!(parse_json_strict(p, b"{} x").is_err(), "trailing characters");
        assert!(parse_json_strict(p, "[".repeat(1000).as_bytes()).is_err(), "nesting limit");
    }
}
