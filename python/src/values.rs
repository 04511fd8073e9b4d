//! The library's results as Python objects, straight from their serde serialization: what
//! `serde_json` writes for the program's `--json` output, built as dicts, lists, floats, ints,
//! strings and None instead of as text. So a result has the keys, their order and the numbers
//! of the program's output: a struct's fields in declaration order, a non-finite float as None
//! (JSON's null), an enum variant as its name.

use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString};
use serde::ser::{self, Serialize};
use std::fmt;

/// `value` as Python objects.
pub(crate) fn to_python<T: Serialize + ?Sized>(py: Python<'_>, value: &T) -> PyResult<PyObject> {
    value.serialize(ToPython { py }).map_err(|Failed(e)| e)
}

/// A serialization that failed: Python's error, or serde's message as a RuntimeError.
struct Failed(PyErr);

impl From<PyErr> for Failed {
    fn from(e: PyErr) -> Self {
        Failed(e)
    }
}

impl fmt::Debug for Failed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(&self.0, f)
    }
}

impl fmt::Display for Failed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(&self.0, f)
    }
}

impl std::error::Error for Failed {}

impl ser::Error for Failed {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        Failed(PyRuntimeError::new_err(msg.to_string()))
    }
}

type Made = Result<PyObject, Failed>;

#[derive(Clone, Copy)]
struct ToPython<'py> {
    py: Python<'py>,
}

impl<'py> ToPython<'py> {
    fn int<T>(self, v: T) -> Made
    where
        T: IntoPyObject<'py, Target = PyInt, Output = Bound<'py, PyInt>>,
        T::Error: Into<PyErr>,
    {
        Ok(v.into_pyobject(self.py).map_err(|e| Failed(e.into()))?.into_any().unbind())
    }

    /// A float; NaN and ±∞ as None, as serde_json writes them null.
    fn float(self, v: f64) -> Made {
        Ok(if v.is_finite() { PyFloat::new(self.py, v).into_any().unbind() } else { self.py.None() })
    }

    fn str(self, v: &str) -> Made {
        Ok(PyString::new(self.py, v).into_any().unbind())
    }

    /// `{variant: value}`, serde_json's form of a variant that carries data.
    fn variant(self, variant: &'static str, value: PyObject) -> Made {
        let d = PyDict::new(self.py);
        d.set_item(variant, value)?;
        Ok(d.into_any().unbind())
    }
}

/// Every integer is a Python int.
macro_rules! ints {
    ($($method:ident: $t:ty),*) => {$(
        fn $method(self, v: $t) -> Made {
            self.int(v)
        }
    )*};
}

impl<'py> ser::Serializer for ToPython<'py> {
    type Ok = PyObject;
    type Error = Failed;
    type SerializeSeq = Seq<'py>;
    type SerializeTuple = Seq<'py>;
    type SerializeTupleStruct = Seq<'py>;
    type SerializeTupleVariant = Seq<'py>;
    type SerializeMap = Map<'py>;
    type SerializeStruct = Map<'py>;
    type SerializeStructVariant = Map<'py>;

    fn serialize_bool(self, v: bool) -> Made {
        Ok(PyBool::new(self.py, v).to_owned().into_any().unbind())
    }
    ints!(
        serialize_i8: i8,
        serialize_i16: i16,
        serialize_i32: i32,
        serialize_i64: i64,
        serialize_i128: i128,
        serialize_u8: u8,
        serialize_u16: u16,
        serialize_u32: u32,
        serialize_u64: u64,
        serialize_u128: u128
    );
    fn serialize_f32(self, v: f32) -> Made {
        // serde_json writes an f32 as its shortest decimal, which a reader takes as the nearest
        // f64 to that decimal, not the f32's own value.
        self.float(v.to_string().parse().unwrap_or(f64::NAN))
    }
    fn serialize_f64(self, v: f64) -> Made {
        self.float(v)
    }
    fn serialize_char(self, v: char) -> Made {
        self.str(v.encode_utf8(&mut [0; 4]))
    }
    fn serialize_str(self, v: &str) -> Made {
        self.str(v)
    }
    fn serialize_bytes(self, v: &[u8]) -> Made {
        Ok(PyList::new(self.py, v.iter().copied())?.into_any().unbind())
    }
    fn serialize_none(self) -> Made {
        Ok(self.py.None())
    }
    fn serialize_some<T: Serialize + ?Sized>(self, value: &T) -> Made {
        value.serialize(self)
    }
    fn serialize_unit(self) -> Made {
        Ok(self.py.None())
    }
    fn serialize_unit_struct(self, _name: &'static str) -> Made {
        Ok(self.py.None())
    }
    fn serialize_unit_variant(self, _name: &'static str, _index: u32, variant: &'static str) -> Made {
        self.str(variant)
    }
    fn serialize_newtype_struct<T: Serialize + ?Sized>(self, _name: &'static str, value: &T) -> Made {
        value.serialize(self)
    }
    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        _name: &'static str,
        _index: u32,
        variant: &'static str,
        value: &T,
    ) -> Made {
        let inner = value.serialize(self)?;
        self.variant(variant, inner)
    }
    fn serialize_seq(self, len: Option<usize>) -> Result<Seq<'py>, Failed> {
        Ok(Seq { to: self, items: Vec::with_capacity(len.unwrap_or(0)), variant: None })
    }
    fn serialize_tuple(self, len: usize) -> Result<Seq<'py>, Failed> {
        self.serialize_seq(Some(len))
    }
    fn serialize_tuple_struct(self, _name: &'static str, len: usize) -> Result<Seq<'py>, Failed> {
        self.serialize_seq(Some(len))
    }
    fn serialize_tuple_variant(
        self,
        _name: &'static str,
        _index: u32,
        variant: &'static str,
        len: usize,
    ) -> Result<Seq<'py>, Failed> {
        Ok(Seq { variant: Some(variant), ..self.serialize_seq(Some(len))? })
    }
    fn serialize_map(self, _len: Option<usize>) -> Result<Map<'py>, Failed> {
        Ok(Map { to: self, dict: PyDict::new(self.py), key: None, variant: None })
    }
    fn serialize_struct(self, _name: &'static str, len: usize) -> Result<Map<'py>, Failed> {
        self.serialize_map(Some(len))
    }
    fn serialize_struct_variant(
        self,
        _name: &'static str,
        _index: u32,
        variant: &'static str,
        len: usize,
    ) -> Result<Map<'py>, Failed> {
        Ok(Map { variant: Some(variant), ..self.serialize_map(Some(len))? })
    }
}

/// A list being built (a sequence or a tuple; `variant` where it is a variant's data).
struct Seq<'py> {
    to: ToPython<'py>,
    items: Vec<PyObject>,
    variant: Option<&'static str>,
}

impl Seq<'_> {
    fn push<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Failed> {
        self.items.push(value.serialize(self.to)?);
        Ok(())
    }
    fn finish(self) -> Made {
        let list = PyList::new(self.to.py, self.items)?.into_any().unbind();
        match self.variant {
            Some(v) => self.to.variant(v, list),
            None => Ok(list),
        }
    }
}

/// The three kinds of sequence serde tells apart are one list here.
macro_rules! seq_kind {
    ($($kind:ident :: $element:ident),*) => {$(
        impl ser::$kind for Seq<'_> {
            type Ok = PyObject;
            type Error = Failed;
            fn $element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Failed> {
                self.push(value)
            }
            fn end(self) -> Made {
                self.finish()
            }
        }
    )*};
}
seq_kind!(
    SerializeSeq::serialize_element,
    SerializeTuple::serialize_element,
    SerializeTupleStruct::serialize_field,
    SerializeTupleVariant::serialize_field
);

/// A dict being built (a map or a struct; `variant` where it is a variant's data).
struct Map<'py> {
    to: ToPython<'py>,
    dict: Bound<'py, PyDict>,
    key: Option<PyObject>,
    variant: Option<&'static str>,
}

impl Map<'_> {
    fn set<T: Serialize + ?Sized>(&mut self, key: impl for<'a> IntoPyObject<'a>, value: &T) -> Result<(), Failed> {
        self.dict.set_item(key, value.serialize(self.to)?)?;
        Ok(())
    }
    fn finish(self) -> Made {
        let dict = self.dict.into_any().unbind();
        match self.variant {
            Some(v) => self.to.variant(v, dict),
            None => Ok(dict),
        }
    }
}

impl ser::SerializeMap for Map<'_> {
    type Ok = PyObject;
    type Error = Failed;
    fn serialize_key<T: Serialize + ?Sized>(&mut self, key: &T) -> Result<(), Failed> {
        // JSON's keys are strings: serde_json writes a number key as its decimal.
        let key = key.serialize(self.to)?;
        let py = self.to.py;
        self.key =
            Some(if key.bind(py).is_instance_of::<PyString>() { key } else { key.bind(py).str()?.into_any().unbind() });
        Ok(())
    }
    fn serialize_value<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Failed> {
        let key = self.key.take().ok_or_else(|| <Failed as ser::Error>::custom("a map value without its key"))?;
        self.set(key, value)
    }
    fn end(self) -> Made {
        self.finish()
    }
}

/// A struct and a struct variant's data are one dict here.
macro_rules! struct_kind {
    ($($kind:ident),*) => {$(
        impl ser::$kind for Map<'_> {
            type Ok = PyObject;
            type Error = Failed;
            fn serialize_field<T: Serialize + ?Sized>(&mut self, key: &'static str, value: &T) -> Result<(), Failed> {
                self.set(key, value)
            }
            fn end(self) -> Made {
                self.finish()
            }
        }
    )*};
}
struct_kind!(SerializeStruct, SerializeStructVariant);
