//! Episodes recorded by `envserver serve --record DIR` (PROTOCOL.md §11): one uncompressed
//! `.npz` per episode, whoever drove the env. Demonstrations for the embedding and Ψ come from
//! here.

use std::io::Read;
use std::path::{Path, PathBuf};

use indexmap::IndexMap;

use super::ndarray::{DType, NdArray};

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be opened or read.
    #[error("cannot read recording {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The demonstrations' directory does not exist.
    #[error("no directory {dir}: record demonstrations with `envserver serve ENV --record {dir}` (or `python -m py_envs.baxter.collect --out {dir}`), or `envserver import` a Minari dataset into it")]
    NoDir {
        /// The directory.
        dir: PathBuf,
    },
    /// The file is not a zip archive of `.npy` arrays.
    #[error("{path} is not an .npz archive: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// An array the format requires is absent.
    #[error("{path} has no array {name:?}; was it written by `envserver serve --record`?")]
    Missing {
        /// The file.
        path: PathBuf,
        /// The array's name.
        name: String,
    },
}

/// One recorded episode: every array by name, plus its decoded `meta_json` and `info_json`.
#[derive(Debug, Clone)]
pub struct Recording {
    /// Where it was read from.
    pub path: PathBuf,
    /// Arrays by name (`obs.<key>`, `action`, `reward`, `terminated`, ...).
    pub arrays: IndexMap<String, NdArray>,
    /// `{env, boot, episode, seed, termination, spec_sha256}`.
    pub meta: serde_json::Value,
    /// The T+1 info maps (reset's first).
    pub info: Vec<serde_json::Value>,
}

impl Recording {
    /// Reads one `.npz` file.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, RecordError> {
        let path = path.as_ref().to_path_buf();
        let format = |message: String| RecordError::Format { path: path.clone(), message };
        let file = std::fs::File::open(&path).map_err(|source| RecordError::Io { path: path.clone(), source })?;
        let mut zip = zip::ZipArchive::new(file).map_err(|e| format(e.to_string()))?;
        let mut arrays = IndexMap::new();
        for i in 0..zip.len() {
            let mut entry = zip.by_index(i).map_err(|e| format(e.to_string()))?;
            let name = entry.name().trim_end_matches(".npy").to_owned();
            let mut bytes = Vec::with_capacity(entry.size() as usize);
            entry.read_to_end(&mut bytes).map_err(|e| format(format!("{name}: {e}")))?;
            arrays.insert(name.clone(), read_npy(&bytes).map_err(|e| format(format!("{name}: {e}")))?);
        }
        let json = |name: &str| -> Result<serde_json::Value, RecordError> {
            let a = arrays.get(name).ok_or_else(|| RecordError::Missing { path: path.clone(), name: name.into() })?;
            serde_json::from_slice(&a.data).map_err(|e| format(format!("{name}: {e}")))
        };
        let meta = json("meta_json")?;
        let info = match json("info_json")? {
            serde_json::Value::Array(items) => items,
            _ => return Err(format("info_json is not a JSON array".into())),
        };
        let rec = Self { path: path.clone(), arrays, meta, info };
        for name in ["action", "reward", "terminated", "truncated", "is_success"] {
            rec.array(name)?;
        }
        Ok(rec)
    }

    /// Every `.npz` file in `dir`, sorted by name.
    pub fn list(dir: impl AsRef<Path>) -> Result<Vec<PathBuf>, RecordError> {
        let dir = dir.as_ref();
        if !dir.is_dir() {
            return Err(RecordError::NoDir { dir: dir.to_path_buf() });
        }
        let io = |source| RecordError::Io { path: dir.to_path_buf(), source };
        let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(io)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "npz"))
            .collect();
        out.sort();
        Ok(out)
    }

    /// A named array, or [`RecordError::Missing`].
    pub fn array(&self, name: &str) -> Result<&NdArray, RecordError> {
        self.arrays.get(name).ok_or_else(|| RecordError::Missing { path: self.path.clone(), name: name.into() })
    }

    /// The observations under `key` (`None` for a non-dict observation space), `[T+1, ...]`.
    pub fn obs(&self, key: Option<&str>) -> Result<&NdArray, RecordError> {
        match key {
            Some(k) => self.array(&format!("obs.{k}")),
            None => self.array("obs"),
        }
    }

    /// Number of steps taken, T.
    pub fn steps(&self) -> usize {
        self.arrays.get("reward").map_or(0, NdArray::len)
    }

    /// The rewards, `[T]`.
    pub fn rewards(&self) -> Result<Vec<f64>, RecordError> {
        Ok(self.array("reward")?.to_f64_vec())
    }
}

/// Parses one `.npy` file (little-endian or byte-sized dtypes of the protocol, C order).
fn read_npy(bytes: &[u8]) -> Result<NdArray, String> {
    let npy = npyz::NpyFile::new(bytes).map_err(|e| e.to_string())?;
    if npy.order() != npyz::Order::C {
        return Err("Fortran-ordered arrays are not supported".into());
    }
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let typestr = npy.dtype().descr();
    let e = |e: std::io::Error| e.to_string();
    let le = |dtype, data: Vec<u8>| Ok(NdArray::from_le(dtype, &shape, data));
    match typestr.as_str() {
        "'|u1'" => le(DType::U8, npy.into_vec::<u8>().map_err(e)?),
        "'|i1'" => le(DType::I8, npy.into_vec::<i8>().map_err(e)?.into_iter().map(|v| v as u8).collect()),
        "'|b1'" => le(DType::Bool, npy.into_vec::<bool>().map_err(e)?.into_iter().map(u8::from).collect()),
        "'<i4'" => le(DType::I32, npy.into_vec::<i32>().map_err(e)?.iter().flat_map(|v| v.to_le_bytes()).collect()),
        "'<i8'" => le(DType::I64, npy.into_vec::<i64>().map_err(e)?.iter().flat_map(|v| v.to_le_bytes()).collect()),
        "'<f4'" => le(DType::F32, npy.into_vec::<f32>().map_err(e)?.iter().flat_map(|v| v.to_le_bytes()).collect()),
        "'<f8'" => le(DType::F64, npy.into_vec::<f64>().map_err(e)?.iter().flat_map(|v| v.to_le_bytes()).collect()),
        other => Err(format!("dtype {other} is not one of the protocol's")),
    }
}
