//! Property-based fuzzing of every reply decoder the agent uses (PROTOCOL.md §2–§7): arbitrary and
//! mutated bytes never panic or allocate without bound, structured replies decode as the spec
//! says (unknown keys ignored, missing or mistyped fields refused), and valid replies round-trip.
//!
//! `PROPTEST_CASES` overrides the 2 000 cases per property.
//!
//! One test target in several files: this file is the harness (the allocation watch, the decoder
//! table and `probe`, the golden replies); the properties are in the modules below.

mod bytes;
mod fields;
mod regressions;
mod roundtrip;
mod wire;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use agent::env::*;
use indexmap::IndexMap;
use proptest::prelude::*;
use serde::de::DeserializeOwned;
use serde::Serialize;

// ---- The largest single allocation a decode makes, per thread (tests run on parallel threads).

struct Watch;

thread_local!(static LARGEST: Cell<usize> = const { Cell::new(0) });

fn note(size: usize) {
    let _ = LARGEST.try_with(|c| c.set(c.get().max(size)));
}

unsafe impl GlobalAlloc for Watch {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        note(l.size());
        System.alloc(l)
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        note(l.size());
        System.alloc_zeroed(l)
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, size: usize) -> *mut u8 {
        note(size);
        System.realloc(p, l, size)
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        System.dealloc(p, l)
    }
}

#[global_allocator]
static ALLOC: Watch = Watch;

/// What a decode of `len` input bytes may allocate at once: serde and the Value visitor cap
/// preallocation from length prefixes at about 1 MiB, and real content grows with the input.
fn budget(len: usize) -> usize {
    (4 << 20) + 128 * len
}

// ---- Every decoder: the canonical re-encoding on success, the message of a typed decode error.

pub(crate) type Decoder = fn(&[u8]) -> Result<Vec<u8>, String>;

pub(crate) fn dec<T: DeserializeOwned + Serialize>(bytes: &[u8]) -> Result<Vec<u8>, String> {
    match decode::<T>(bytes) {
        Ok(x) => Ok(encode(&x)),
        Err(e @ EnvError::Decode(_)) => Err(e.to_string()),
        Err(e) => panic!("decode returned an error that is not EnvError::Decode: {e:?}"),
    }
}

const DECODERS: [(&str, Decoder); 12] = [
    ("EnvSpec", dec::<EnvSpec>),
    ("Status", dec::<Status>),
    ("AcquireReply", dec::<AcquireReply>),
    ("ResetReply", dec::<ResetReply>),
    ("StepReply", dec::<StepReply>),
    ("RenderReply", dec::<RenderReply>),
    ("ReleaseReply", dec::<ReleaseReply>),
    ("Error", dec::<ErrorReply>),
    ("StepBatchReply", dec::<StepBatchReply>),
    ("Value", dec::<Value>),
    ("NdArray", dec::<NdArray>),
    ("Space", dec::<Space>),
];

pub(crate) fn decoder(kind: &str) -> Decoder {
    DECODERS.iter().find(|(k, _)| *k == kind).unwrap_or_else(|| panic!("no decoder for {kind}")).1
}

/// Decodes `bytes` with `d`: bounded allocation, and an accepted input re-encodes to a fixpoint.
pub(crate) fn probe(name: &str, d: Decoder, bytes: &[u8]) {
    LARGEST.with(|c| c.set(0));
    let out = d(bytes);
    let largest = LARGEST.with(Cell::get);
    assert!(
        largest <= budget(bytes.len()),
        "{name}: {largest} bytes allocated at once for a {}-byte input {bytes:02x?}",
        bytes.len()
    );
    if let Ok(re) = out {
        assert_eq!(d(&re), Ok(re.clone()), "{name}: the re-encoding of an accepted input is not a fixpoint");
    }
}

pub(crate) fn probe_all(bytes: &[u8]) {
    for (name, d) in DECODERS {
        probe(name, d, bytes);
    }
}

/// The watch itself works: a 64 MiB buffer is seen.
#[test]
fn the_allocation_watch_sees_a_large_allocation() {
    LARGEST.with(|c| c.set(0));
    drop(std::hint::black_box(Vec::<u8>::with_capacity(64 << 20)));
    assert!(LARGEST.with(Cell::get) >= 64 << 20);
}

fn cases() -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(2000)
}

pub(crate) fn config() -> ProptestConfig {
    ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() }
}

/// The golden reply vectors with their message kind.
pub(crate) fn golden_replies() -> Vec<(String, Vec<u8>)> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../schemas/golden");
    let index: IndexMap<String, String> =
        serde_json::from_str(&std::fs::read_to_string(dir.join("index.json")).unwrap()).unwrap();
    let replies = ["EnvSpec", "Status", "AcquireReply", "ResetReply", "StepReply", "RenderReply", "ReleaseReply"];
    let out: Vec<_> = index
        .into_iter()
        .filter(|(_, kind)| replies.contains(&kind.as_str()) || kind == "Error" || kind == "StepBatchReply")
        .map(|(name, kind)| (kind, std::fs::read(dir.join(format!("{name}.msgpack"))).unwrap()))
        .collect();
    assert!(out.len() >= 20, "expected every golden reply, found {}", out.len());
    out
}

/// Length prefixes that claim ~4 GiB (or 64 Ki) with no data behind them.
pub(crate) const HUGE: [&[u8]; 8] = [
    &[0xdb, 0xff, 0xff, 0xff, 0xff],       // str 32
    &[0xc6, 0xff, 0xff, 0xff, 0xff],       // bin 32
    &[0xdd, 0xff, 0xff, 0xff, 0xff],       // array 32
    &[0xdf, 0xff, 0xff, 0xff, 0xff],       // map 32
    &[0xc9, 0xff, 0xff, 0xff, 0xff, 0x01], // ext 32
    &[0xda, 0xff, 0xff],                   // str 16
    &[0xdc, 0xff, 0xff],                   // array 16
    &[0xde, 0xff, 0xff],                   // map 16
];
