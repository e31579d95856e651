//! Spaces, mirroring Gymnasium's (PROTOCOL.md §3).

use indexmap::IndexMap;
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::error::EnvError;
use super::ndarray::{element_count, DType, NdArray};
use super::value::Value;

/// An observation or action space. Decoding one checks §3's rules ([`Space::validate`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", try_from = "WireSpace")]
pub enum Space {
    /// A box of `shape` with per-element bounds.
    Box {
        /// Element type.
        dtype: DType,
        /// Dimensions.
        shape: Vec<u64>,
        /// Lower bounds (same dtype and shape).
        low: NdArray,
        /// Upper bounds (same dtype and shape).
        high: NdArray,
    },
    /// Integers `start .. start + n`.
    Discrete {
        /// Number of values.
        n: u64,
        /// The smallest value.
        start: i64,
    },
    /// Independent integers, `start[i] .. start[i] + nvec[i]`.
    MultiDiscrete {
        /// Number of values per element (int64).
        nvec: NdArray,
        /// Smallest value per element (int64).
        start: NdArray,
    },
    /// Independent bits (int8 on the wire).
    MultiBinary {
        /// Dimensions.
        shape: Vec<u64>,
    },
    /// Named sub-spaces, in order.
    Dict {
        /// Name to sub-space.
        spaces: IndexMap<String, Space>,
    },
    /// Positional sub-spaces.
    Tuple {
        /// The sub-spaces.
        spaces: Vec<Space>,
    },
}

/// [`Space`] as decoded, before its rules are checked (sub-spaces are checked as they decode).
#[derive(Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", expecting = "internally tagged enum Space")]
enum WireSpace {
    Box { dtype: DType, shape: Vec<u64>, low: NdArray, high: NdArray },
    Discrete { n: u64, start: i64 },
    MultiDiscrete { nvec: NdArray, start: NdArray },
    MultiBinary { shape: Vec<u64> },
    Dict { spaces: IndexMap<String, Space> },
    Tuple { spaces: Vec<Space> },
}

impl TryFrom<WireSpace> for Space {
    type Error = String;

    fn try_from(w: WireSpace) -> Result<Self, String> {
        let s = match w {
            WireSpace::Box { dtype, shape, low, high } => Self::Box { dtype, shape, low, high },
            WireSpace::Discrete { n, start } => Self::Discrete { n, start },
            WireSpace::MultiDiscrete { nvec, start } => Self::MultiDiscrete { nvec, start },
            WireSpace::MultiBinary { shape } => Self::MultiBinary { shape },
            WireSpace::Dict { spaces } => Self::Dict { spaces },
            WireSpace::Tuple { spaces } => Self::Tuple { spaces },
        };
        s.well_formed().map(|()| s)
    }
}

impl Space {
    /// Checks PROTOCOL.md §3's rules, for this space and every sub-space: a box's `low`/`high`
    /// have its dtype and shape, hold no NaN and `low <= high`; a discrete `n >= 1`; a
    /// multi-discrete's `nvec`/`start` are int64 of one shape with every `nvec >= 1`; a
    /// multi-binary's element count fits in memory. [`Space::sample`] and [`Space::check`] rely
    /// on them.
    pub fn validate(&self) -> Result<(), EnvError> {
        self.well_formed().map_err(EnvError::Decode)
    }

    /// [`Space::validate`]'s check, with the broken rule as a plain message for serde.
    fn well_formed(&self) -> Result<(), String> {
        match self {
            Self::Box { dtype, shape, low, high } => {
                for (name, a) in [("low", low), ("high", high)] {
                    check_array(a, *dtype, shape)
                        .map_err(|e| format!("box {name}: {e}; §3 requires the box's dtype and shape"))?;
                }
                // NaN or crossed bounds have no value between them (and make `sample` panic).
                match first_unordered(low, high) {
                    Some(i) => Err(format!(
                        "box bounds at element {i} are low = {}, high = {}; §3 requires low <= high and no NaN",
                        element(low, i),
                        element(high, i)
                    )),
                    None => Ok(()),
                }
            }
            Self::Discrete { n: 0, .. } => Err("discrete space with n = 0; §3 requires n >= 1".into()),
            Self::Discrete { .. } => Ok(()),
            Self::MultiDiscrete { nvec, start } => {
                for (name, a) in [("nvec", nvec), ("start", start)] {
                    check_array(a, DType::I64, &nvec.shape)
                        .map_err(|e| format!("multi_discrete {name}: {e}; §3 requires int64 arrays of one shape"))?;
                }
                match int64s(nvec).position(|n| n < 1) {
                    Some(i) => Err(format!("multi_discrete nvec[{i}] < 1; §3 requires every count >= 1")),
                    None => Ok(()),
                }
            }
            // Its values are int8 arrays of this shape, which §2 cannot size when it overflows.
            Self::MultiBinary { shape } => match element_count(shape) {
                Some(_) => Ok(()),
                None => Err(format!("multi_binary shape {shape:?} has more elements than fit in memory")),
            },
            Self::Dict { spaces } => {
                spaces.iter().try_for_each(|(k, s)| s.well_formed().map_err(|e| format!("{k}: {e}")))
            }
            Self::Tuple { spaces } => {
                spaces.iter().enumerate().try_for_each(|(i, s)| s.well_formed().map_err(|e| format!("{i}: {e}")))
            }
        }
    }

    /// Shape of a box space's values (`None` for other kinds).
    pub fn box_shape(&self) -> Option<Vec<usize>> {
        match self {
            Self::Box { shape, .. } => Some(shape.iter().map(|&d| d as usize).collect()),
            _ => None,
        }
    }

    /// A box's bounds as f64 vectors.
    pub fn box_bounds(&self) -> Option<(Vec<f64>, Vec<f64>)> {
        match self {
            Self::Box { low, high, .. } => Some((low.to_f64_vec(), high.to_f64_vec())),
            _ => None,
        }
    }

    /// A sub-space of a dict space.
    pub fn get(&self, key: &str) -> Option<&Space> {
        match self {
            Self::Dict { spaces } => spaces.get(key),
            _ => None,
        }
    }

    /// Checks that `v` is a value of this space, with the reason when it is not. The server
    /// checks again; checking here turns a round trip into a local error.
    pub fn check(&self, v: &Value) -> Result<(), String> {
        match (self, v) {
            (Self::Box { dtype, shape, low, high }, Value::NdArray(a)) => {
                check_array(a, *dtype, shape)?;
                let (x, lo, hi) = (a.to_f64_vec(), low.to_f64_vec(), high.to_f64_vec());
                if x.iter().any(|v| !v.is_finite()) && dtype.is_float() {
                    return Err("value holds NaN or inf".into());
                }
                match x.iter().zip(lo.iter().zip(&hi)).position(|(v, (l, h))| v < l || v > h) {
                    Some(i) => Err(format!("element {i} = {} is outside [{}, {}]", x[i], lo[i], hi[i])),
                    None => Ok(()),
                }
            }
            (Self::Discrete { n, start }, v) => {
                let i = v.as_i64().ok_or("a discrete value must be an int")?;
                if i < *start || (i - start) as u64 >= *n {
                    return Err(format!("{i} is outside [{start}, {})", *start + *n as i64));
                }
                Ok(())
            }
            (Self::MultiDiscrete { nvec, start }, Value::NdArray(a)) => {
                check_array(a, DType::I64, &nvec.shape)?;
                let (x, n, s) = (a.to_f64_vec(), nvec.to_f64_vec(), start.to_f64_vec());
                match (0..x.len()).find(|&i| x[i] < s[i] || x[i] >= s[i] + n[i]) {
                    Some(i) => Err(format!("element {i} = {} is outside its range", x[i])),
                    None => Ok(()),
                }
            }
            (Self::MultiBinary { shape }, Value::NdArray(a)) => {
                check_array(a, DType::I8, shape)?;
                match a.data.iter().any(|&b| b > 1) {
                    true => Err("multi-binary values must be 0 or 1".into()),
                    false => Ok(()),
                }
            }
            (Self::Dict { spaces }, Value::Map(m)) => {
                if m.len() != spaces.len() || spaces.keys().any(|k| !m.contains_key(k)) {
                    return Err(format!("dict keys {:?} differ from {:?}", m.keys(), spaces.keys()));
                }
                spaces.iter().try_for_each(|(k, s)| s.check(&m[k]).map_err(|e| format!("{k}: {e}")))
            }
            (Self::Tuple { spaces }, Value::Array(items)) => {
                if items.len() != spaces.len() {
                    return Err(format!("tuple of {} items, the space has {}", items.len(), spaces.len()));
                }
                spaces
                    .iter()
                    .zip(items)
                    .enumerate()
                    .try_for_each(|(i, (s, v))| s.check(v).map_err(|e| format!("{i}: {e}")))
            }
            (s, v) => Err(format!("a {} value cannot be {}", s.kind(), kind_of(v))),
        }
    }

    /// A uniformly random value (infinite box bounds sample a standard normal instead).
    pub fn sample(&self, rng: &mut impl Rng) -> Value {
        match self {
            Self::Box { dtype, shape, low, high } => {
                let dims: Vec<usize> = shape.iter().map(|&d| d as usize).collect();
                let x: Vec<f64> = low
                    .to_f64_vec()
                    .into_iter()
                    .zip(high.to_f64_vec())
                    .map(|(l, h)| match (l.is_finite(), h.is_finite()) {
                        (true, true) => l + (h - l) * rng.random::<f64>(),
                        _ => (rng.random::<f64>() - 0.5).clamp(l, h),
                    })
                    .collect();
                Value::NdArray(encode_f64(*dtype, &dims, &x))
            }
            Self::Discrete { n, start } => Value::int(start + rng.random_range(0..*n) as i64),
            Self::MultiDiscrete { nvec, start } => {
                let dims: Vec<usize> = nvec.shape.iter().map(|&d| d as usize).collect();
                let x: Vec<i64> = nvec
                    .to_f64_vec()
                    .iter()
                    .zip(start.to_f64_vec())
                    .map(|(&n, s)| s as i64 + rng.random_range(0..n as i64))
                    .collect();
                Value::NdArray(NdArray::from_i64(&dims, &x))
            }
            Self::MultiBinary { shape } => {
                let dims: Vec<usize> = shape.iter().map(|&d| d as usize).collect();
                let n: usize = dims.iter().product();
                Value::NdArray(NdArray::from_le(DType::I8, &dims, (0..n).map(|_| rng.random_range(0..2u8)).collect()))
            }
            Self::Dict { spaces } => Value::Map(spaces.iter().map(|(k, s)| (k.clone(), s.sample(rng))).collect()),
            Self::Tuple { spaces } => Value::Array(spaces.iter().map(|s| s.sample(rng)).collect()),
        }
    }

    /// The wire name of this kind of space.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Box { .. } => "box",
            Self::Discrete { .. } => "discrete",
            Self::MultiDiscrete { .. } => "multi_discrete",
            Self::MultiBinary { .. } => "multi_binary",
            Self::Dict { .. } => "dict",
            Self::Tuple { .. } => "tuple",
        }
    }
}

/// The elements of an int64 array.
fn int64s(a: &NdArray) -> impl Iterator<Item = i64> + '_ {
    a.data.chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().unwrap()))
}

/// The first element where `low <= high` fails (NaN included), compared in the arrays' own dtype
/// (int64 through f64 would round), for two valid arrays of one dtype and shape.
fn first_unordered(low: &NdArray, high: &NdArray) -> Option<usize> {
    match low.dtype {
        DType::I64 => int64s(low).zip(int64s(high)).position(|(l, h)| l > h),
        // Every other dtype converts to f64 exactly; NaN is unordered, so it fails too.
        _ => low
            .to_f64_vec()
            .into_iter()
            .zip(high.to_f64_vec())
            .position(|(l, h)| l.partial_cmp(&h).is_none_or(|o| o.is_gt())),
    }
}

/// Element `i` of a valid array, written exactly.
fn element(a: &NdArray, i: usize) -> String {
    match a.dtype {
        DType::I64 => int64s(a).nth(i).map_or_else(String::new, |v| v.to_string()),
        _ => a.to_f64_vec().get(i).map_or_else(String::new, |v| v.to_string()),
    }
}

fn check_array(a: &NdArray, dtype: DType, shape: &[u64]) -> Result<(), String> {
    if a.dtype != dtype {
        return Err(format!("dtype {} differs from the space's {dtype}", a.dtype));
    }
    if a.shape != shape {
        return Err(format!("shape {:?} differs from the space's {shape:?}", a.shape));
    }
    a.validate().map_err(|e| e.to_string())
}

fn kind_of(v: &Value) -> &'static str {
    match v {
        Value::Nil => "nil",
        Value::Bool(_) => "a bool",
        Value::UInt(_) | Value::Int(_) => "an int",
        Value::Float(_) => "a float",
        Value::Str(_) => "a str",
        Value::Bin(_) => "bin",
        Value::Array(_) => "an array",
        Value::Map(_) => "a map",
        Value::NdArray(_) => "an ndarray",
    }
}

/// Encodes f64 values as an array of `dtype` (rounding toward zero for integer dtypes).
pub fn encode_f64(dtype: DType, shape: &[usize], x: &[f64]) -> NdArray {
    let data: Vec<u8> = match dtype {
        DType::F32 => x.iter().flat_map(|&v| (v as f32).to_le_bytes()).collect(),
        DType::F64 => x.iter().flat_map(|&v| v.to_le_bytes()).collect(),
        DType::I32 => x.iter().flat_map(|&v| (v as i32).to_le_bytes()).collect(),
        DType::I64 => x.iter().flat_map(|&v| (v as i64).to_le_bytes()).collect(),
        DType::U8 => x.iter().map(|&v| v as u8).collect(),
        DType::I8 => x.iter().map(|&v| v as i8 as u8).collect(),
        DType::Bool => x.iter().map(|&v| (v != 0.0) as u8).collect(),
    };
    NdArray::from_le(dtype, shape, data)
}
