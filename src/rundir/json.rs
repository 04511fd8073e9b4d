//! The JSON files of a run directory (`events.json`, `checkpoint.json`, `stopped.json`): how
//! they are written and read.
//!
//! - Event records and the files written pretty are written with their object keys in
//!   lexicographic order. serde_json's `Map` (a `BTreeMap` without its `preserve_order`
//!   feature) has always ordered them so, and the files of format 2 are compared byte for byte:
//!   a resumed run must write what an uninterrupted one writes.
//! - serde_json writes a non-finite f64 as `null`. Reading maps it back: a `null` where a
//!   number belongs reads as NaN, a `null` where a fixed-length array of numbers belongs as
//!   that many NaN, and a `null` list as an empty one (files of earlier versions wrote `null`
//!   where a value was not computed).
//! - Errors name the file, the line of a syntax error, and the key of a value of the wrong
//!   type (`events[3].bracket[1]`).

use crate::{Error, Result};
use serde::de::{self, DeserializeOwned, DeserializeSeed, IntoDeserializer, MapAccess, SeqAccess, Visitor};
use serde::{Serialize, Serializer};
use serde_json::Value;
use std::path::Path;

/// `value` as a JSON tree: objects with their keys in lexicographic order.
fn tree<T: Serialize>(value: &T) -> Value {
    serde_json::to_value(value).expect("run files hold only string-keyed maps")
}

/// The text of a JSON run file written pretty: keys in lexicographic order, two-space
/// indentation, a final newline.
pub(crate) fn to_pretty_text<T: Serialize>(value: &T) -> String {
    serde_json::to_string_pretty(&tree(value)).expect("a JSON tree serializes") + "\n"
}

/// The compact text of a JSON run file (the checkpoint, rewritten after every step): keys in
/// the order the type declares them, except where a field asks for [`keys_sorted`].
pub(crate) fn to_compact_text<T: Serialize>(value: &T) -> String {
    serde_json::to_string(value).expect("run files serialize to JSON")
}

/// `serialize_with` for a field written with its keys in lexicographic order (the event
/// records inside the checkpoint, as in `events.json`).
pub(crate) fn keys_sorted<T: Serialize, S: Serializer>(
    value: &T,
    serializer: S,
) -> std::result::Result<S::Ok, S::Error> {
    tree(value).serialize(serializer)
}

/// Read the text of the JSON file `path` as a `T` by the module's rules; `what` names what the
/// file should be in messages ("an events file").
pub(crate) fn from_text<T: DeserializeOwned>(text: &str, path: &Path, what: &str) -> Result<T> {
    let value: Value =
        serde_json::from_str(text).map_err(|e| Error::at_line(path, e.line().max(1), format!("not {what}: {e}")))?;
    T::deserialize(Lenient(&value)).map_err(|e| {
        // The key path is built as `.events[3].bracket`: no leading dot.
        Error::in_file(path, format!("not {what}: {}", e.to_string().replacen("key '.", "key '", 1)))
    })
}

/// Read a `T` from a part of a JSON tree by the module's rules: the value of `key` in an
/// object, or (`key` None) the object itself, for a type whose keys lie beside others in it (a
/// part of an event record). Errors name the key path below the tree.
pub(crate) fn from_tree<T: DeserializeOwned>(
    value: &Value,
    key: Option<&str>,
) -> std::result::Result<T, serde_json::Error> {
    T::deserialize(Lenient(value)).map_err(|e| match key {
        Some(k) => at(format!(".{k}"), e),
        None => e,
    })
}

/// Read the JSON file `path` (see [`from_text`]).
pub(crate) fn read<T: DeserializeOwned>(path: &Path, what: &str) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    from_text(&text, path, what)
}

/// The error `e` met at `segment` (`.key` or `[index]`) of the tree: the key path is built
/// from the innermost value outwards.
fn at(segment: String, e: serde_json::Error) -> serde_json::Error {
    let inner = e.to_string();
    // A key missing from an object is named by its own path (`points[0].hplus.chi`), as a
    // value of the wrong type is.
    let missing = inner.strip_prefix("missing field `").and_then(|rest| rest.split_once('`')).map(|(key, _)| key);
    let message = match (inner.strip_prefix("key '"), missing) {
        (Some(rest), _) => format!("key '{segment}{rest}"),
        (None, Some(key)) => format!("key '{segment}.{key}': missing"),
        (None, None) => format!("key '{segment}': {inner}"),
    };
    de::Error::custom(message)
}

/// A JSON tree read by the module's rules (see [`from_text`]).
struct Lenient<'a>(&'a Value);

impl<'de> de::Deserializer<'de> for Lenient<'_> {
    type Error = serde_json::Error;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> std::result::Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_unit(),
            Value::Bool(b) => visitor.visit_bool(*b),
            Value::Number(n) => match (n.as_u64(), n.as_i64(), n.as_f64()) {
                (Some(u), _, _) => visitor.visit_u64(u),
                (None, Some(i), _) => visitor.visit_i64(i),
                (None, None, Some(f)) => visitor.visit_f64(f),
                (None, None, None) => Err(de::Error::custom(format!("the number {n} is not an f64"))),
            },
            Value::String(s) => visitor.visit_str(s),
            Value::Array(items) => visit_array(items, visitor),
            Value::Object(map) => {
                let mut access = Fields { entries: map.iter(), key: None, value: None };
                visitor.visit_map(&mut access)
            }
        }
    }

    fn deserialize_f64<V: Visitor<'de>>(self, visitor: V) -> std::result::Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_f64(f64::NAN),
            _ => self.deserialize_any(visitor),
        }
    }

    fn deserialize_f32<V: Visitor<'de>>(self, visitor: V) -> std::result::Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_f32(f32::NAN),
            _ => self.deserialize_any(visitor),
        }
    }

    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> std::result::Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_none(),
            _ => visitor.visit_some(self),
        }
    }

    fn deserialize_seq<V: Visitor<'de>>(self, visitor: V) -> std::result::Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visit_array(&[], visitor),
            _ => self.deserialize_any(visitor),
        }
    }

    fn deserialize_tuple<V: Visitor<'de>>(self, len: usize, visitor: V) -> std::result::Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visit_array(&vec![Value::Null; len], visitor),
            _ => self.deserialize_any(visitor),
        }
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> std::result::Result<V::Value, Self::Error> {
        visitor.visit_newtype_struct(self)
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        name: &'static str,
        variants: &'static [&'static str],
        visitor: V,
    ) -> std::result::Result<V::Value, Self::Error> {
        match self.0 {
            // A unit variant, written as its name.
            Value::String(s) => visitor.visit_enum(s.as_str().into_deserializer()),
            // Variants with data are read by serde_json itself (no NaN rule inside: run files
            // hold none).
            other => other.clone().deserialize_enum(name, variants, visitor),
        }
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 char str string bytes byte_buf unit unit_struct
        tuple_struct map struct identifier ignored_any
    }
}

fn visit_array<'de, V: Visitor<'de>>(items: &[Value], visitor: V) -> std::result::Result<V::Value, serde_json::Error> {
    let mut access = Items { items: items.iter().enumerate() };
    let value = visitor.visit_seq(&mut access)?;
    match access.items.len() {
        0 => Ok(value),
        left => Err(de::Error::invalid_length(items.len(), &format!("{} elements", items.len() - left).as_str())),
    }
}

/// The elements of an array.
struct Items<'a> {
    items: std::iter::Enumerate<std::slice::Iter<'a, Value>>,
}

impl<'de> SeqAccess<'de> for Items<'_> {
    type Error = serde_json::Error;

    fn next_element_seed<T: DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> std::result::Result<Option<T::Value>, Self::Error> {
        match self.items.next() {
            Some((k, v)) => seed.deserialize(Lenient(v)).map(Some).map_err(|e| at(format!("[{k}]"), e)),
            None => Ok(None),
        }
    }

    fn size_hint(&self) -> Option<usize> {
        Some(self.items.len())
    }
}

/// The entries of an object.
struct Fields<'a> {
    entries: serde_json::map::Iter<'a>,
    key: Option<&'a str>,
    value: Option<&'a Value>,
}

impl<'de> MapAccess<'de> for Fields<'_> {
    type Error = serde_json::Error;

    fn next_key_seed<K: DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> std::result::Result<Option<K::Value>, Self::Error> {
        match self.entries.next() {
            Some((k, v)) => {
                self.key = Some(k);
                self.value = Some(v);
                seed.deserialize(k.as_str().into_deserializer()).map(Some)
            }
            None => Ok(None),
        }
    }

    fn next_value_seed<V: DeserializeSeed<'de>>(&mut self, seed: V) -> std::result::Result<V::Value, Self::Error> {
        let value = self.value.take().ok_or_else(|| de::Error::custom("a value asked for before its key"))?;
        let key = self.key.unwrap_or("");
        seed.deserialize(Lenient(value)).map_err(|e| at(format!(".{key}"), e))
    }

    fn size_hint(&self) -> Option<usize> {
        Some(self.entries.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
    struct Record {
        count: usize,
        value: f64,
        pair: [f64; 2],
        series: Vec<[f64; 2]>,
        maybe: Option<bool>,
        inner: Vec<Inner>,
    }

    #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
    struct Inner {
        zeta: f64,
        alpha: u32,
    }

    #[test]
    fn nan_is_written_as_null_and_read_back_as_nan_with_sorted_keys() {
        let r = Record {
            count: 3,
            value: f64::NAN,
            pair: [1.5, f64::NAN],
            series: vec![[0.1, 2.0]],
            maybe: None,
            inner: vec![Inner { zeta: f64::NAN, alpha: 7 }],
        };
        let text = to_pretty_text(&r);
        assert!(text.find("\"alpha\"").unwrap() < text.find("\"zeta\"").unwrap(), "{text}");
        assert!(text.find("\"count\"").unwrap() < text.find("\"value\"").unwrap(), "{text}");
        let back: Record = from_text(&text, Path::new("r.json"), "a record").unwrap();
        assert!(back.value.is_nan() && back.pair[1].is_nan() && back.inner[0].zeta.is_nan());
        assert_eq!((back.count, back.pair[0], back.inner[0].alpha, back.maybe), (3, 1.5, 7, None));
        assert_eq!(to_pretty_text(&back), text);
    }

    #[test]
    fn null_arrays_read_as_nan_or_empty_and_errors_name_the_key() {
        let text = r#"{"count": 1, "value": 2, "pair": null, "series": null, "maybe": true,
                       "inner": [{"zeta": 1.0, "alpha": 2}, {"zeta": "x", "alpha": 2}]}"#;
        let e = from_text::<Record>(text, Path::new("r.json"), "a record").unwrap_err().to_string();
        assert!(e.contains("r.json") && e.contains("key 'inner[1].zeta'") && e.contains("invalid type"), "{e}");
        let ok = text.replace("\"x\"", "3");
        let r: Record = from_text(&ok, Path::new("r.json"), "a record").unwrap();
        assert!(r.pair.iter().all(|v| v.is_nan()) && r.series.is_empty() && r.value == 2.0);
        let e = from_text::<Record>("{\"count\": 1,\n]", Path::new("r.json"), "a record").unwrap_err().to_string();
        assert!(e.contains("r.json:2"), "{e}");
        let lacking = ok.replace("\"zeta\": 3, ", "");
        let e = from_text::<Record>(&lacking, Path::new("r.json"), "a record").unwrap_err().to_string();
        assert!(e.contains("key 'inner[1].zeta': missing"), "{e}");
    }
}
