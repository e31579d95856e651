//! Dynamic protocol values: observations, actions, `info`, `metadata`, `options`.
//!
//! A map with exactly the keys `dtype` (a known dtype name), `shape` (array of uints) and `data`
//! (bin) is an [`NdArray`]; every other map stays a map with its key order kept, so a decoded
//! value re-encodes to the same canonical bytes (PROTOCOL.md §2).

use std::fmt;

use indexmap::IndexMap;
use serde::de::{self, MapAccess, SeqAccess, Visitor};
use serde::ser::{SerializeMap, SerializeSeq};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::ndarray::{DType, NdArray};

/// An ordered string-keyed map, as `info` and dict observations are.
pub type Map = IndexMap<String, Value>;

/// Any value the protocol carries.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// nil
    Nil,
    /// bool
    Bool(bool),
    /// A non-negative integer.
    UInt(u64),
    /// A negative integer.
    Int(i64),
    /// A float (always float 64 on the wire).
    Float(f64),
    /// A string.
    Str(String),
    /// Raw bytes.
    Bin(Vec<u8>),
    /// An array (tuple observations, lists in `info`).
    Array(Vec<Value>),
    /// A map (dict observations, `info`).
    Map(Map),
    /// An ndarray (box values, images).
    NdArray(NdArray),
}

impl Value {
    /// The ndarray inside, if this is one.
    pub fn as_ndarray(&self) -> Option<&NdArray> {
        match self {
            Self::NdArray(a) => Some(a),
            _ => None,
        }
    }

    /// The map inside, if this is one.
    pub fn as_map(&self) -> Option<&Map> {
        match self {
            Self::Map(m) => Some(m),
            _ => None,
        }
    }

    /// An entry of a map value.
    pub fn get(&self, key: &str) -> Option<&Value> {
        self.as_map().and_then(|m| m.get(key))
    }

    /// The value as a bool, if it is one.
    pub fn as_bool(&self) -> Option<bool> {
        match self {
            Self::Bool(b) => Some(*b),
            _ => None,
        }
    }

    /// The value as an i64, if it is an integer that fits.
    pub fn as_i64(&self) -> Option<i64> {
        match *self {
            Self::Int(i) => Some(i),
            Self::UInt(u) => i64::try_from(u).ok(),
            _ => None,
        }
    }

    /// The value as an f64, if it is a number.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Self::Float(f) => Some(f),
            Self::Int(i) => Some(i as f64),
            Self::UInt(u) => Some(u as f64),
            _ => None,
        }
    }

    /// The value as a str, if it is one.
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Self::Str(s) => Some(s),
            _ => None,
        }
    }

    /// An integer value (a discrete action).
    pub fn int(i: i64) -> Self {
        if i < 0 {
            Self::Int(i)
        } else {
            Self::UInt(i as u64)
        }
    }

    /// The JSON meaning used by the golden vectors: bin as `{"$bin": hex}`, NaN/inf as strings.
    pub fn to_json(&self) -> serde_json::Value {
        use serde_json::Value as J;
        let bin = |b: &[u8]| {
            let hex: String = b.iter().map(|x| format!("{x:02x}")).collect();
            serde_json::json!({ "$bin": hex })
        };
        match self {
            Self::Nil => J::Null,
            Self::Bool(b) => J::Bool(*b),
            Self::UInt(u) => J::from(*u),
            Self::Int(i) => J::from(*i),
            Self::Float(f) if f.is_nan() => J::from("NaN"),
            Self::Float(f) if f.is_infinite() => J::from(if *f > 0.0 { "Infinity" } else { "-Infinity" }),
            Self::Float(f) => J::from(*f),
            Self::Str(s) => J::from(s.as_str()),
            Self::Bin(b) => bin(b),
            Self::Array(a) => J::Array(a.iter().map(Self::to_json).collect()),
            Self::Map(m) => J::Object(m.iter().map(|(k, v)| (k.clone(), v.to_json())).collect()),
            Self::NdArray(a) => serde_json::json!({
                "dtype": a.dtype.name(),
                "shape": a.shape,
                "data": bin(&a.data),
            }),
        }
    }
}

impl From<NdArray> for Value {
    fn from(a: NdArray) -> Self {
        Self::NdArray(a)
    }
}

impl Serialize for Value {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Nil => s.serialize_unit(),
            Self::Bool(b) => s.serialize_bool(*b),
            Self::UInt(u) => s.serialize_u64(*u),
            Self::Int(i) => s.serialize_i64(*i),
            Self::Float(f) => s.serialize_f64(*f),
            Self::Str(v) => s.serialize_str(v),
            Self::Bin(b) => s.serialize_bytes(b),
            Self::Array(a) => {
                let mut seq = s.serialize_seq(Some(a.len()))?;
                for v in a {
                    seq.serialize_element(v)?;
                }
                seq.end()
            }
            Self::Map(m) => {
                let mut map = s.serialize_map(Some(m.len()))?;
                for (k, v) in m {
                    map.serialize_entry(k, v)?;
                }
                map.end()
            }
            Self::NdArray(a) => a.serialize(s),
        }
    }
}

struct ValueVisitor;

impl<'de> Visitor<'de> for ValueVisitor {
    type Value = Value;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a msgpack value")
    }
    fn visit_unit<E>(self) -> Result<Value, E> {
        Ok(Value::Nil)
    }
    fn visit_none<E>(self) -> Result<Value, E> {
        Ok(Value::Nil)
    }
    fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        Value::deserialize(d)
    }
    fn visit_bool<E>(self, b: bool) -> Result<Value, E> {
        Ok(Value::Bool(b))
    }
    fn visit_u64<E>(self, u: u64) -> Result<Value, E> {
        Ok(Value::UInt(u))
    }
    fn visit_i64<E>(self, i: i64) -> Result<Value, E> {
        Ok(Value::int(i))
    }
    fn visit_f32<E>(self, f: f32) -> Result<Value, E> {
        Ok(Value::Float(f as f64))
    }
    fn visit_f64<E>(self, f: f64) -> Result<Value, E> {
        Ok(Value::Float(f))
    }
    fn visit_str<E>(self, v: &str) -> Result<Value, E> {
        Ok(Value::Str(v.to_owned()))
    }
    fn visit_string<E>(self, v: String) -> Result<Value, E> {
        Ok(Value::Str(v))
    }
    fn visit_bytes<E>(self, b: &[u8]) -> Result<Value, E> {
        Ok(Value::Bin(b.to_vec()))
    }
    fn visit_byte_buf<E>(self, b: Vec<u8>) -> Result<Value, E> {
        Ok(Value::Bin(b))
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        let mut out = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(4096));
        while let Some(v) = seq.next_element()? {
            out.push(v);
        }
        Ok(Value::Array(out))
    }
    fn visit_map<A: MapAccess<'de>>(self, mut access: A) -> Result<Value, A::Error> {
        let mut m = Map::with_capacity(access.size_hint().unwrap_or(0).min(4096));
        while let Some((k, v)) = access.next_entry::<String, Value>()? {
            m.insert(k, v);
        }
        match as_ndarray(&m) {
            Some(Ok(a)) => Ok(Value::NdArray(a)),
            Some(Err(msg)) => Err(de::Error::custom(msg)),
            None => Ok(Value::Map(m)),
        }
    }
}

/// `Some` when the map is shaped like an ndarray: then `Ok` if it is a valid one.
fn as_ndarray(m: &Map) -> Option<Result<NdArray, String>> {
    if m.len() != 3 {
        return None;
    }
    let (Some(Value::Str(dtype)), Some(Value::Array(shape)), Some(Value::Bin(data))) =
        (m.get("dtype"), m.get("shape"), m.get("data"))
    else {
        return None;
    };
    let dtype = DType::from_name(dtype)?;
    let shape: Option<Vec<u64>> = shape
        .iter()
        .map(|d| match d {
            Value::UInt(u) => Some(*u),
            _ => None,
        })
        .collect();
    let a = NdArray { dtype, shape: shape?, data: data.clone() };
    Some(a.well_formed().map(|()| a))
}

impl<'de> Deserialize<'de> for Value {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(ValueVisitor)
    }
}
