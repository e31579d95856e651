//! The protocol's ndarray: `{dtype, shape, data}`, little-endian, C order (PROTOCOL.md §2).

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::error::EnvError;

/// Element type of an [`NdArray`], spelled as numpy spells it on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DType {
    /// `uint8`
    U8,
    /// `int8` (Gymnasium's MultiBinary)
    I8,
    /// `int32`
    I32,
    /// `int64`
    I64,
    /// `float32`
    F32,
    /// `float64`
    F64,
    /// `bool`, one byte per element, 0 or 1
    Bool,
}

impl DType {
    /// All dtypes the protocol knows.
    pub const ALL: [DType; 7] = [Self::U8, Self::I8, Self::I32, Self::I64, Self::F32, Self::F64, Self::Bool];

    /// The wire name (`"float32"`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Self::U8 => "uint8",
            Self::I8 => "int8",
            Self::I32 => "int32",
            Self::I64 => "int64",
            Self::F32 => "float32",
            Self::F64 => "float64",
            Self::Bool => "bool",
        }
    }

    /// Parses a wire name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|d| d.name() == name)
    }

    /// Bytes per element.
    pub fn itemsize(self) -> usize {
        match self {
            Self::U8 | Self::I8 | Self::Bool => 1,
            Self::I32 | Self::F32 => 4,
            Self::I64 | Self::F64 => 8,
        }
    }

    /// Whether the dtype is a floating-point type.
    pub fn is_float(self) -> bool {
        matches!(self, Self::F32 | Self::F64)
    }
}

impl std::fmt::Display for DType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Serialize for DType {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for DType {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        Self::from_name(&name).ok_or_else(|| serde::de::Error::custom(format!("unknown dtype {name:?}")))
    }
}

/// An n-dimensional array as it travels on the wire. Decoding it checks `data` against `shape`
/// ([`NdArray::validate`]), wherever it sits in a message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "WireNdArray")]
pub struct NdArray {
    /// Element type.
    pub dtype: DType,
    /// Dimensions, C order.
    pub shape: Vec<u64>,
    /// `prod(shape) * itemsize` bytes, little-endian.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `prod(shape)`, or `None` when it does not fit a `usize`.
pub(crate) fn element_count(shape: &[u64]) -> Option<usize> {
    // A zero dimension empties the array whatever the other dimensions claim.
    if shape.contains(&0) {
        return Some(0);
    }
    shape.iter().try_fold(1usize, |n, &d| n.checked_mul(usize::try_from(d).ok()?))
}

/// The fields as decoded, before [`NdArray`] checks that they agree.
#[derive(Deserialize)]
#[serde(expecting = "struct NdArray")]
struct WireNdArray {
    dtype: DType,
    shape: Vec<u64>,
    #[serde(with = "serde_bytes")]
    data: Vec<u8>,
}

impl TryFrom<WireNdArray> for NdArray {
    type Error = String;

    fn try_from(w: WireNdArray) -> Result<Self, String> {
        let a = Self { dtype: w.dtype, shape: w.shape, data: w.data };
        a.well_formed().map(|()| a)
    }
}

impl NdArray {
    /// Number of elements `prod(shape)`, or `None` when it does not fit a `usize`.
    pub fn checked_len(&self) -> Option<usize> {
        element_count(&self.shape)
    }

    /// Number of elements `prod(shape)`; `usize::MAX` when that overflows, which a validated
    /// array never does.
    pub fn len(&self) -> usize {
        self.checked_len().unwrap_or(usize::MAX)
    }

    /// Whether the array has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Checks that `data` holds exactly `prod(shape)` elements (PROTOCOL.md §2).
    pub fn validate(&self) -> Result<(), EnvError> {
        self.well_formed().map_err(EnvError::Decode)
    }

    /// [`NdArray::validate`]'s check, with the reason as a plain message for serde.
    pub(crate) fn well_formed(&self) -> Result<(), String> {
        // Checked: a product that wraps could match a short (even empty) `data`.
        let Some(want) = self.checked_len().and_then(|n| n.checked_mul(self.dtype.itemsize())) else {
            return Err(format!(
                "ndarray of shape {:?} and dtype {} claims more bytes than fit in memory \
                 (prod(shape) × itemsize overflows), so no data can match it",
                self.shape, self.dtype
            ));
        };
        if self.data.len() != want {
            return Err(format!(
                "ndarray of shape {:?} and dtype {} needs {want} bytes, got {}",
                self.shape,
                self.dtype,
                self.data.len()
            ));
        }
        Ok(())
    }

    /// A `float32` array.
    pub fn from_f32(shape: &[usize], values: &[f32]) -> Self {
        Self::from_le(DType::F32, shape, values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    /// A `float64` array.
    pub fn from_f64(shape: &[usize], values: &[f64]) -> Self {
        Self::from_le(DType::F64, shape, values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    /// An `int64` array.
    pub fn from_i64(shape: &[usize], values: &[i64]) -> Self {
        Self::from_le(DType::I64, shape, values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    /// A `uint8` array.
    pub fn from_u8(shape: &[usize], values: &[u8]) -> Self {
        Self::from_le(DType::U8, shape, values.to_vec())
    }

    /// An array of `dtype` from its raw little-endian bytes.
    pub fn from_le(dtype: DType, shape: &[usize], data: Vec<u8>) -> Self {
        let shape: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
        debug_assert_eq!(shape.iter().product::<u64>() as usize * dtype.itemsize(), data.len());
        Self { dtype, shape, data }
    }

    /// Every element converted to `f64` (exact for all protocol dtypes but large int64s).
    pub fn to_f64_vec(&self) -> Vec<f64> {
        let d = &self.data;
        match self.dtype {
            DType::U8 => d.iter().map(|&b| b as f64).collect(),
            DType::I8 => d.iter().map(|&b| b as i8 as f64).collect(),
            DType::Bool => d.iter().map(|&b| (b != 0) as u8 as f64).collect(),
            DType::I32 => d.chunks_exact(4).map(|c| i32::from_le_bytes(c.try_into().unwrap()) as f64).collect(),
            DType::I64 => d.chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f64).collect(),
            DType::F32 => d.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64).collect(),
            DType::F64 => d.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect(),
        }
    }

    /// Every element converted to `f32`.
    pub fn to_f32_vec(&self) -> Vec<f32> {
        match self.dtype {
            DType::F32 => self.data.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect(),
            _ => self.to_f64_vec().into_iter().map(|v| v as f32).collect(),
        }
    }
}
