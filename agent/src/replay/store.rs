//! [`Replay::save`] and [`Replay::load`]: the buffer's held rows in a safetensors file, the
//! sampler's state in its metadata; the joints column `q` only when the buffer keeps joints.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};

use super::{Replay, ReplayError};

type View<'a> = (&'static str, Dtype, Vec<usize>, &'a [u8]);

impl Replay {
    /// Writes the buffer, and the sampler's state, to a safetensors file.
    pub fn save(&self, path: &Path) -> Result<(), ReplayError> {
        let err = |message: String| ReplayError::File { path: path.display().to_string(), message };
        // Only the held rows: until the ring wraps they are rows 0..len, afterwards all of them.
        let c = self.len;
        let f32s = |v: &[f32], width: usize| v[..c * width].iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let (z, a, r, zn) =
            (f32s(&self.z, self.state), f32s(&self.a, self.action), f32s(&self.r, 1), f32s(&self.z_next, self.state));
        let q = f32s(&self.q, self.joints);
        let views = [
            ("z", Dtype::F32, vec![c, self.state], &z[..]),
            ("a", Dtype::F32, vec![c, self.action], &a[..]),
            ("r", Dtype::F32, vec![c], &r[..]),
            ("z_next", Dtype::F32, vec![c, self.state], &zn[..]),
            ("terminated", Dtype::U8, vec![c], &self.terminated[..c]),
            ("truncated", Dtype::U8, vec![c], &self.truncated[..c]),
        ]
        .into_iter()
        .chain(self.joints_view(&q))
        .map(|(name, dtype, shape, data)| {
            Ok((name, TensorView::new(dtype, shape, data).map_err(|e| err(e.to_string()))?))
        })
        .collect::<Result<Vec<_>, ReplayError>>()?;
        let meta = HashMap::from([
            ("capacity".to_owned(), self.capacity.to_string()),
            ("len".to_owned(), self.len.to_string()),
            ("head".to_owned(), self.head.to_string()),
            ("pushed".to_owned(), self.pushed.to_string()),
            ("rng".to_owned(), serde_json::to_string(&self.rng).map_err(|e| err(e.to_string()))?),
        ]);
        let tmp = path.with_extension("tmp");
        let bytes = safetensors::serialize(views, Some(meta)).map_err(|e| err(e.to_string()))?;
        std::fs::write(&tmp, sorted_metadata(bytes).map_err(err)?).map_err(|e| err(e.to_string()))?;
        std::fs::rename(&tmp, path).map_err(|e| err(e.to_string()))
    }

    /// Reads a buffer written by [`Replay::save`]; it must hold the sizes this run expects.
    pub fn load(path: &Path, state: usize, action: usize) -> Result<Self, ReplayError> {
        let p = path.display().to_string();
        let err = |message: String| ReplayError::File { path: p.clone(), message };
        let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| err(e.to_string()))?;
        let meta = meta.metadata().clone().ok_or_else(|| err("no metadata".into()))?;
        let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| err(e.to_string()))?;
        let get = |name: &str| st.tensor(name).map_err(|e| err(format!("{name}: {e}")));
        let f32s = |name: &str| -> Result<Vec<f32>, ReplayError> {
            Ok(get(name)?.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect())
        };
        let field = |k: &str| meta.get(k).cloned().ok_or_else(|| err(format!("metadata lacks {k}")));
        let num = |k: &str| -> Result<usize, ReplayError> { field(k)?.parse().map_err(|e| err(format!("{k}: {e}"))) };
        let z = get("z")?;
        let found = (z.shape()[1], get("a")?.shape()[1]);
        if found != (state, action) {
            return Err(ReplayError::Mismatch { path: p.clone(), found, want: (state, action) });
        }
        let (capacity, len) = (num("capacity")?, num("len")?);
        if z.shape()[0] != len || len > capacity {
            return Err(err(format!("holds {} rows for len {len} and capacity {capacity}", z.shape()[0])));
        }
        // Zeroed allocations the size of the capacity, with the rows copied in: the pages past
        // `len` stay untouched (as in `new`), where resizing a loaded vector would write them all.
        let grown = |v: Vec<f32>, width: usize| {
            let mut out = vec![0.0; capacity * width];
            out[..v.len()].copy_from_slice(&v);
            out
        };
        let flags = |name: &str| -> Result<Vec<u8>, ReplayError> {
            let data = get(name)?.data();
            let mut out = vec![0; capacity];
            out[..data.len()].copy_from_slice(data);
            Ok(out)
        };
        // A buffer saved without joints (or before they were kept) keeps none.
        let (joints, q) = match st.tensor("q") {
            Ok(view) if view.shape().len() == 2 && view.shape()[0] == len => {
                (view.shape()[1], grown(f32s("q")?, view.shape()[1]))
            }
            Ok(view) => return Err(err(format!("q: {:?} rows for len {len}", view.shape()))),
            Err(_) => (0, Vec::new()),
        };
        Ok(Self {
            capacity,
            state,
            action,
            z: grown(f32s("z")?, state),
            a: grown(f32s("a")?, action),
            r: grown(f32s("r")?, 1),
            z_next: grown(f32s("z_next")?, state),
            terminated: flags("terminated")?,
            truncated: flags("truncated")?,
            len,
            head: num("head")?,
            pushed: field("pushed")?.parse().map_err(|e| err(format!("pushed: {e}")))?,
            rng: serde_json::from_str(&field("rng")?).map_err(|e| err(format!("rng: {e}")))?,
            truncation_terminal: false,
            n_step: None,
            joints,
            q,
        })
    }

    /// The joints column, when the buffer keeps joints.
    fn joints_view<'a>(&self, q: &'a [u8]) -> Option<View<'a>> {
        (self.joints > 0).then(|| ("q", Dtype::F32, vec![self.len, self.joints], q))
    }
}

/// safetensors writes its metadata map in `HashMap` order, which changes from process to process;
/// the same buffer must give the same bytes, so the header is rewritten with the metadata sorted.
fn sorted_metadata(bytes: Vec<u8>) -> Result<Vec<u8>, String> {
    let bad = || "safetensors wrote a malformed header".to_owned();
    let n = u64::from_le_bytes(bytes.get(..8).ok_or_else(bad)?.try_into().map_err(|_| bad())?) as usize;
    let header = bytes.get(8..8 + n).ok_or_else(bad)?;
    let mut json: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(header).map_err(|e| e.to_string())?;
    if let Some(serde_json::Value::Object(meta)) = json.get_mut("__metadata__") {
        let mut entries: Vec<_> = std::mem::take(meta).into_iter().collect();
        entries.sort_by(|a, b| a.0.cmp(&b.0));
        meta.extend(entries);
    }
    let mut text = serde_json::to_vec(&json).map_err(|e| e.to_string())?;
    // The data section stays 8-byte aligned, as the format asks: pad the header with spaces.
    text.resize(text.len().div_ceil(8) * 8, b' ');
    let mut out = Vec::with_capacity(8 + text.len() + bytes.len() - 8 - n);
    out.extend((text.len() as u64).to_le_bytes());
    out.extend(text);
    out.extend(&bytes[8 + n..]);
    Ok(out)
}
