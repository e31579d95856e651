//! TensorBoard event files: a run's scalars where `tensorboard --logdir runs/` looks for them.
//!
//! The format is TensorFlow's record file of `Event` protobuf messages. Each record is the
//! payload's length (u64, little-endian), the masked CRC-32C of those 8 bytes, the payload and
//! its masked CRC-32C. The first event holds `file_version = "brain.Event:2"`. The messages
//! (tensorflow/core/util/event.proto and summary.proto) are small enough to encode here:
//!
//! - `Event`: `wall_time` (1, double), `step` (2, int64), `file_version` (3, string),
//!   `summary` (5), `session_log` (7).
//! - `Summary`: repeated `value` (1). `Summary.Value`: `tag` (1, string), `simple_value` (2, float).
//! - `SessionLog`: `status` (1, enum; START = 1).
//!
//! A resumed run opens a new file that begins with `SessionLog.START` at the episode it resumes
//! from. TensorBoard then drops the old file's events from that step on, as `metrics.csv`
//! drops its rows.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// The prefix TensorBoard looks for in a directory.
pub const PREFIX: &str = "events.out.tfevents.";

/// Why an event file could not be written.
#[derive(Debug, thiserror::Error)]
#[error("TensorBoard event file {path}: {source}; check that the run directory is writable")]
pub struct EventError {
    /// The file.
    pub path: PathBuf,
    /// The cause.
    pub source: std::io::Error,
}

/// The CRC-32C of `data` as TensorFlow masks it (so that a CRC of data holding CRCs stays strong).
pub fn masked_crc(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited field (wire type 2).
fn bytes_field(out: &mut Vec<u8>, field: u32, data: &[u8]) {
    varint(out, u64::from(field << 3 | 2));
    varint(out, data.len() as u64);
    out.extend_from_slice(data);
}

fn event(wall_time: f64, step: i64, body: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut e = vec![1 << 3 | 1];
    e.extend_from_slice(&wall_time.to_le_bytes());
    varint(&mut e, 2 << 3);
    varint(&mut e, step as u64);
    body(&mut e);
    e
}

fn summary(scalars: &[(&str, f32)]) -> Vec<u8> {
    let mut s = Vec::new();
    for (tag, v) in scalars {
        let mut value = Vec::new();
        bytes_field(&mut value, 1, tag.as_bytes());
        value.push(2 << 3 | 5);
        value.extend_from_slice(&v.to_le_bytes());
        bytes_field(&mut s, 1, &value);
    }
    s
}

/// One framed record of `payload`.
pub fn record(payload: &[u8]) -> Vec<u8> {
    let len = (payload.len() as u64).to_le_bytes();
    let mut r = Vec::with_capacity(payload.len() + 16);
    r.extend_from_slice(&len);
    r.extend_from_slice(&masked_crc(&len).to_le_bytes());
    r.extend_from_slice(payload);
    r.extend_from_slice(&masked_crc(payload).to_le_bytes());
    r
}

fn now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

/// An open event file that scalars are appended to, flushed after every step.
pub struct EventWriter {
    file: File,
    path: PathBuf,
}

impl EventWriter {
    /// A new event file in `dir`, named to sort after any already there (TensorBoard reads a
    /// directory's files in name order). `resumed_at`: the step a resumed run continues from,
    /// written as `SessionLog.START` so that older events from that step on are dropped.
    pub fn create(dir: &Path, resumed_at: Option<u64>) -> Result<Self, EventError> {
        let err = |path: &Path, source| EventError { path: path.to_path_buf(), source };
        let newest = std::fs::read_dir(dir)
            .map_err(|e| err(dir, e))?
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter_map(|n| n.strip_prefix(PREFIX)?.split('.').next()?.parse::<u64>().ok())
            .max();
        let secs = now() as u64;
        let secs = newest.map_or(secs, |n| secs.max(n + 1));
        let host = std::fs::read_to_string("/etc/hostname").unwrap_or_default();
        let host: String = host.trim().chars().filter(|c| c.is_ascii_alphanumeric() || *c == '-').collect();
        let path = dir.join(format!(
            "{PREFIX}{secs:010}.{}.{}",
            if host.is_empty() { "host" } else { &host },
            std::process::id()
        ));
        let file = File::create(&path).map_err(|e| err(&path, e))?;
        let mut w = Self { file, path };
        let version = event(now(), 0, |e| bytes_field(e, 3, b"brain.Event:2"));
        w.write(&version)?;
        if let Some(step) = resumed_at {
            let start = event(now(), step as i64, |e| bytes_field(e, 7, &[1 << 3, 1]));
            w.write(&start)?;
        }
        w.flush()?;
        Ok(w)
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write(&mut self, payload: &[u8]) -> Result<(), EventError> {
        let r = record(payload);
        self.file.write_all(&r).map_err(|source| EventError { path: self.path.clone(), source })
    }

    fn flush(&mut self) -> Result<(), EventError> {
        self.file.flush().map_err(|source| EventError { path: self.path.clone(), source })
    }

    /// Appends one event holding `scalars` (tag, value) at `step`, and flushes it, so that a
    /// live TensorBoard sees it at once.
    pub fn scalars(&mut self, step: u64, scalars: &[(&str, f32)]) -> Result<(), EventError> {
        let e = event(now(), step as i64, |e| bytes_field(e, 5, &summary(scalars)));
        self.write(&e)?;
        self.flush()
    }
}

/// The numeric fields of a serialisable row, in order, as TensorBoard scalars: numbers as they
/// are, booleans as 0 or 1. Strings and NaN (which serialises as null) are left out.
pub fn numeric_fields<T: serde::Serialize>(row: &T) -> Vec<(String, f32)> {
    let serde_json::Value::Object(map) = serde_json::to_value(row).unwrap_or_default() else {
        return Vec::new();
    };
    map.into_iter()
        .filter_map(|(k, v)| match v {
            serde_json::Value::Number(n) => n.as_f64().map(|x| (k, x as f32)),
            serde_json::Value::Bool(b) => Some((k, f32::from(u8::from(b)))),
            _ => None,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_and_its_mask_match_the_published_values() {
        // CRC-32C check value of "123456789" (RFC 3720 B.4 lists the polynomial; 0xE3069283 is
        // the catalogued check value). The mask, worked by hand: rotr15(0xE3069283) = 0x2507C60D,
        // + 0xA282EAD8 = 0xC78AB0E5.
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(masked_crc(b"123456789"), 0xC78A_B0E5);
    }

    #[test]
    fn a_scalar_event_encodes_as_protobuf_by_hand() {
        let e = event(1.5, 300, |e| bytes_field(e, 5, &summary(&[("a", 2.0)])));
        let mut want = vec![0x09];
        want.extend_from_slice(&1.5f64.to_le_bytes());
        // step 300 = 0b1_0010_1100: varint 0xAC 0x02
        want.extend_from_slice(&[0x10, 0xAC, 0x02]);
        // summary (field 5, 10 bytes) > value (field 1, 8 bytes) > tag "a" (3 bytes), simple_value 2.0 (5)
        want.extend_from_slice(&[0x2a, 10, 0x0a, 8, 0x0a, 1, b'a', 0x15]);
        want.extend_from_slice(&2.0f32.to_le_bytes());
        assert_eq!(e, want);
        let r = record(&e);
        assert_eq!(&r[..8], &(e.len() as u64).to_le_bytes());
        assert_eq!(r.len(), e.len() + 16);
    }

    #[test]
    fn numeric_fields_keep_numbers_and_flags_and_drop_text_and_nan() {
        #[derive(serde::Serialize)]
        struct Row {
            n: u64,
            x: f64,
            ok: bool,
            why: String,
            gone: f64,
        }
        let r = Row { n: 3, x: 0.5, ok: true, why: "t".into(), gone: f64::NAN };
        let f = numeric_fields(&r);
        assert_eq!(f, vec![("n".to_string(), 3.0), ("x".to_string(), 0.5), ("ok".to_string(), 1.0)]);
    }
}
