//! Property-based fuzzing of every reply decoder the agent uses (PROTOCOL.md §2–§7): arbitrary and
//! mutated bytes never panic or allocate without bound, structured replies decode as the spec
//! says (unknown keys ignored, missing or mistyped fields refused), and valid replies round-trip.
//!
//! `PROPTEST_CASES` overrides the 2 000 cases per property.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use agent::env::*;
use indexmap::IndexMap;
use proptest::collection::vec;
use proptest::prelude::*;
use proptest::sample::select;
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

type Decoder = fn(&[u8]) -> Result<Vec<u8>, String>;

fn dec<T: DeserializeOwned + Serialize>(bytes: &[u8]) -> Result<Vec<u8>, String> {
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

fn decoder(kind: &str) -> Decoder {
    DECODERS.iter().find(|(k, _)| *k == kind).unwrap_or_else(|| panic!("no decoder for {kind}")).1
}

/// Decodes `bytes` with `d`: bounded allocation, and an accepted input re-encodes to a fixpoint.
fn probe(name: &str, d: Decoder, bytes: &[u8]) {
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

fn probe_all(bytes: &[u8]) {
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

fn config() -> ProptestConfig {
    ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() }
}

/// The golden reply vectors with their message kind.
fn golden_replies() -> Vec<(String, Vec<u8>)> {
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
const HUGE: [&[u8]; 8] = [
    &[0xdb, 0xff, 0xff, 0xff, 0xff],       // str 32
    &[0xc6, 0xff, 0xff, 0xff, 0xff],       // bin 32
    &[0xdd, 0xff, 0xff, 0xff, 0xff],       // array 32
    &[0xdf, 0xff, 0xff, 0xff, 0xff],       // map 32
    &[0xc9, 0xff, 0xff, 0xff, 0xff, 0x01], // ext 32
    &[0xda, 0xff, 0xff],                   // str 16
    &[0xdc, 0xff, 0xff],                   // array 16
    &[0xde, 0xff, 0xff],                   // map 16
];

// ---- Property 1: arbitrary and mutated bytes.

/// Bytes biased toward msgpack markers, so that maps, arrays and length prefixes are common.
fn wire_bytes() -> impl Strategy<Value = Vec<u8>> {
    let markers = vec![
        0x80, 0x81, 0x83, 0x85, 0x8f, 0x90, 0x91, 0x93, 0xa0, 0xa1, 0xa4, 0xa5, 0xc0, 0xc2, 0xc3, 0xc4, 0xc5, 0xc6,
        0xc7, 0xca, 0xcb, 0xcc, 0xcf, 0xd0, 0xd3, 0xd4, 0xd9, 0xda, 0xdb, 0xdc, 0xdd, 0xde, 0xdf, 0xff,
    ];
    vec(prop_oneof![any::<u8>(), select(markers)], 0..256)
}

#[derive(Clone, Debug)]
enum Edit {
    Truncate(usize),
    Flip(usize, u8),
    Insert(usize, Vec<u8>),
    Overwrite(usize, Vec<u8>),
    Delete(usize, usize),
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let chunk = || prop_oneof![vec(any::<u8>(), 1..6), select(HUGE.to_vec()).prop_map(<[u8]>::to_vec)];
    let edit = prop_oneof![
        any::<usize>().prop_map(Edit::Truncate),
        (any::<usize>(), 1..=255u8).prop_map(|(i, m)| Edit::Flip(i, m)),
        (any::<usize>(), chunk()).prop_map(|(i, c)| Edit::Insert(i, c)),
        (any::<usize>(), chunk()).prop_map(|(i, c)| Edit::Overwrite(i, c)),
        (any::<usize>(), 1..8usize).prop_map(|(i, n)| Edit::Delete(i, n)),
    ];
    vec(edit, 1..4)
}

fn apply(mut b: Vec<u8>, edits: &[Edit]) -> Vec<u8> {
    for e in edits {
        let at = |i: usize, b: &Vec<u8>| i % (b.len() + 1);
        match e {
            Edit::Truncate(i) => b.truncate(at(*i, &b)),
            Edit::Flip(i, m) if !b.is_empty() => {
                let i = i % b.len();
                b[i] ^= m;
            }
            Edit::Flip(..) => {}
            Edit::Insert(i, c) => {
                let i = at(*i, &b);
                b.splice(i..i, c.iter().copied());
            }
            Edit::Overwrite(i, c) => {
                let i = at(*i, &b);
                let end = (i + c.len()).min(b.len());
                b.splice(i..end, c.iter().copied());
            }
            Edit::Delete(i, n) => {
                let i = at(*i, &b);
                b.drain(i..(i + n).min(b.len()));
            }
        }
    }
    b
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn arbitrary_bytes_never_panic_nor_allocate_unboundedly(bytes in wire_bytes()) {
        probe_all(&bytes);
    }

    #[test]
    fn mutated_golden_replies_never_panic_nor_allocate_unboundedly(
        (_kind, bytes) in select(golden_replies()),
        edits in edits(),
    ) {
        probe_all(&apply(bytes, &edits));
    }
}

/// Exhaustive over small edits of every golden reply: every truncation, and a ~4 GiB length
/// prefix inserted at every offset (decoded by its own type and by the generic Value).
#[test]
fn every_truncation_and_huge_prefix_of_every_golden_reply_is_refused_cheaply() {
    for (kind, bytes) in golden_replies() {
        for n in 0..bytes.len() {
            probe_all(&bytes[..n]);
            assert!(decoder(&kind)(&bytes[..n]).is_err(), "{kind} truncated to {n} bytes decoded");
        }
        for at in 0..=bytes.len() {
            for h in HUGE {
                let mut b = bytes.clone();
                b.splice(at..at, h.iter().copied());
                probe(&kind, decoder(&kind), &b);
                probe("Value", dec::<Value>, &b);
            }
        }
    }
}

/// A nesting bomb must be refused by rmp-serde's depth limit (1024), and what the limit lets
/// through must not overflow a 2 MiB stack, the size of the tokio workers that decode replies (an
/// overflow aborts this whole test binary).
#[test]
fn deep_nesting_is_refused_or_decoded_on_a_2_mib_stack() {
    let nested = |open: &[u8], depth: usize| {
        let mut b = open.repeat(depth);
        b.push(0xc0);
        b
    };
    let run = std::thread::Builder::new().stack_size(2 << 20).spawn(move || {
        for open in [&[0x91u8][..], &[0x81, 0xa1, b'a']] {
            probe_all(&nested(open, 100_000));
            assert!(decode::<Value>(&nested(open, 100_000)).is_err());
            assert!(decode::<Value>(&nested(open, 1000)).is_ok());
        }
        // Tuple spaces nested 500 deep (two msgpack levels each), read through serde's buffering
        // of internally tagged enums.
        let mut space = encode(&Space::Discrete { n: 2, start: 0 });
        for _ in 0..500 {
            let mut outer = vec![0x82, 0xa4];
            outer.extend(b"type\xa5tuple\xa6spaces\x91");
            outer.extend(space);
            space = outer;
        }
        probe("Space", dec::<Space>, &space);
        assert!(decode::<Space>(&space).is_ok());
    });
    run.unwrap().join().unwrap();
}

// ---- A small msgpack writer, to build maps the crate's own types cannot express (wide ints,
// float 32 scalars, wrong types, missing and unknown fields).

#[derive(Clone, Debug)]
enum W {
    Nil,
    Bool(bool),
    U(u64),
    UWide(u64),
    I(i64),
    F32(f32),
    F64(f64),
    Str(String),
    Bin(Vec<u8>),
    Arr(Vec<W>),
    Map(Vec<(String, W)>),
    /// Bytes already encoded (a value of one of the crate's types).
    Raw(Vec<u8>),
}

fn put(w: &W, out: &mut Vec<u8>) {
    use rmp::encode::*;
    match w {
        W::Nil => write_nil(out).unwrap(),
        W::Bool(b) => write_bool(out, *b).unwrap(),
        W::U(u) => drop(write_uint(out, *u).unwrap()),
        W::UWide(u) => write_u64(out, *u).unwrap(),
        W::I(i) => drop(write_sint(out, *i).unwrap()),
        W::F32(f) => write_f32(out, *f).unwrap(),
        W::F64(f) => write_f64(out, *f).unwrap(),
        W::Str(s) => write_str(out, s).unwrap(),
        W::Bin(b) => write_bin(out, b).unwrap(),
        W::Arr(a) => {
            write_array_len(out, a.len() as u32).unwrap();
            a.iter().for_each(|x| put(x, out));
        }
        W::Map(m) => {
            write_map_len(out, m.len() as u32).unwrap();
            for (k, v) in m {
                write_str(out, k).unwrap();
                put(v, out);
            }
        }
        W::Raw(b) => out.extend(b),
    }
}

fn bytes_of(w: &W) -> Vec<u8> {
    let mut out = Vec::new();
    put(w, &mut out);
    out
}

fn nd(dtype: &str, shape: &[u64], data: Vec<u8>) -> W {
    let shape = W::Arr(shape.iter().map(|&d| W::U(d)).collect());
    W::Map(vec![("dtype".into(), W::Str(dtype.into())), ("shape".into(), shape), ("data".into(), W::Bin(data))])
}

fn entries(kv: &[(&str, W)]) -> W {
    W::Map(kv.iter().map(|(k, v)| (k.to_string(), v.clone())).collect())
}

/// A valid ndarray of small shape.
fn ndarray() -> impl Strategy<Value = NdArray> {
    (select(DType::ALL.to_vec()), vec(0u64..4, 0..4)).prop_flat_map(|(d, s)| nd_of(d, s))
}

fn nd_of(dtype: DType, shape: Vec<u64>) -> impl Strategy<Value = NdArray> {
    let n = shape.iter().product::<u64>() as usize * dtype.itemsize();
    vec(any::<u8>(), n).prop_map(move |data| NdArray { dtype, shape: shape.clone(), data })
}

/// Any valid value, written with wide ints and float 32 scalars too. Map keys start with `k`, so
/// no map is accidentally shaped like an ndarray.
fn any_w() -> impl Strategy<Value = W> {
    let leaf = prop_oneof![
        Just(W::Nil),
        any::<bool>().prop_map(W::Bool),
        any::<u64>().prop_map(W::U),
        any::<u64>().prop_map(W::UWide),
        any::<i64>().prop_map(W::I),
        any::<f32>().prop_map(W::F32),
        any::<f64>().prop_map(W::F64),
        "\\PC{0,6}".prop_map(W::Str),
        vec(any::<u8>(), 0..6).prop_map(W::Bin),
        ndarray().prop_map(|a| W::Raw(encode(&a))),
    ];
    leaf.prop_recursive(3, 24, 4, |inner| {
        prop_oneof![vec(inner.clone(), 0..4).prop_map(W::Arr), vec(("k[a-z]{0,3}", inner), 0..4).prop_map(W::Map)]
    })
}

/// An ndarray-shaped map whose data does not fit its (small) shape.
fn bad_nd() -> impl Strategy<Value = W> {
    (select(DType::ALL.to_vec()), vec(0u64..4, 0..4), vec(any::<u8>(), 0..40))
        .prop_filter("data must not fit", |(d, s, data)| {
            s.iter().product::<u64>() as usize * d.itemsize() != data.len()
        })
        .prop_map(|(d, s, data)| nd(d.name(), &s, data))
}

// ---- Property 2: structured replies with wrong, missing and unknown fields.

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    U64,
    OptU64,
    Str,
    OptStr,
    Bool,
    F64,
    OptF64,
    Map,
    Value,
    NdArray,
    Space,
    Pair,
    /// A duration: `ttl_s` (§7).
    Seconds,
    Timeouts,
    Constraints,
}

impl Kind {
    fn optional(self) -> bool {
        matches!(self, Kind::OptU64 | Kind::OptStr | Kind::OptF64)
    }

    fn valid(self) -> BoxedStrategy<W> {
        let uint = prop_oneof![any::<u64>().prop_map(W::U), any::<u64>().prop_map(W::UWide)];
        // §2: a float 32 scalar MUST be accepted where a float is expected; NaN and inf are floats.
        let float = prop_oneof![any::<f64>().prop_map(W::F64), any::<f32>().prop_map(W::F32)];
        match self {
            Kind::U64 => uint.boxed(),
            Kind::OptU64 => prop_oneof![uint, Just(W::Nil)].boxed(),
            Kind::Str => "\\PC{0,8}".prop_map(W::Str).boxed(),
            Kind::OptStr => prop_oneof!["\\PC{0,8}".prop_map(W::Str), Just(W::Nil)].boxed(),
            Kind::Bool => any::<bool>().prop_map(W::Bool).boxed(),
            Kind::F64 => float.boxed(),
            Kind::OptF64 => prop_oneof![float, Just(W::Nil)].boxed(),
            Kind::Map => vec(("k[a-z]{0,3}", any_w()), 0..4).prop_map(W::Map).boxed(),
            Kind::Value => any_w().boxed(),
            Kind::NdArray => ndarray().prop_map(|a| W::Raw(encode(&a))).boxed(),
            Kind::Space => space().prop_map(|s| W::Raw(encode(&s))).boxed(),
            Kind::Pair => vec(float, 2).prop_map(W::Arr).boxed(),
            Kind::Seconds => seconds_w().boxed(),
            Kind::Timeouts => (seconds_w(), seconds_w())
                .prop_map(|(r, s)| entries(&[("step_s", s), ("reset_s", r), ("later", W::Nil)]))
                .boxed(),
            Kind::Constraints => vec(constraint(), 0..3).prop_map(|c| W::Raw(encode(&c))).boxed(),
        }
    }

    /// Values of a type the field does not have. Not included because serde accepts them, which
    /// the spec does not forbid a client to do: ints where a float is expected, and a UTF-8 bin
    /// where a str is expected.
    fn wrong(self) -> BoxedStrategy<W> {
        let nil = Just(W::Nil);
        let boolean = any::<bool>().prop_map(W::Bool);
        let neg = (i64::MIN..0).prop_map(W::I);
        let uint = any::<u64>().prop_map(W::U);
        let float = any::<f64>().prop_map(W::F64);
        let text = "[a-z]{0,4}".prop_map(W::Str);
        let bin = vec(any::<u8>(), 0..4).prop_map(W::Bin);
        // `[nil]`: serde also reads a struct from an array of its fields, so only a bad one.
        let arr = Just(W::Arr(vec![W::Nil]));
        let map = Just(entries(&[("k", W::Nil)]));
        let f32nd = nd("float32", &[1], vec![0; 4]);
        match self {
            Kind::U64 => prop_oneof![neg, float, text, boolean, nil, arr, map, bin].boxed(),
            Kind::OptU64 => prop_oneof![neg, float, text, boolean, arr, map, bin].boxed(),
            Kind::Str => prop_oneof![uint, neg, float, boolean, nil, arr, map].boxed(),
            Kind::OptStr => prop_oneof![uint, neg, float, boolean, arr, map].boxed(),
            Kind::Bool => prop_oneof![uint, neg, float, text, nil, arr, map, bin].boxed(),
            Kind::F64 => prop_oneof![text, boolean, nil, arr, map, bin].boxed(),
            Kind::OptF64 => prop_oneof![text, boolean, arr, map, bin].boxed(),
            Kind::Map => prop_oneof![
                uint,
                float,
                text,
                boolean,
                nil,
                arr,
                bin,
                bad_nd().prop_map(|a| W::Map(vec![("k".into(), a)]))
            ]
            .boxed(),
            // Any msgpack is a Value, but a malformed ndarray is not, also deep inside.
            Kind::Value => prop_oneof![
                bad_nd(),
                bad_nd().prop_map(|a| W::Map(vec![("kimage".into(), a)])),
                bad_nd().prop_map(|a| W::Arr(vec![W::U(1), a])),
            ]
            .boxed(),
            Kind::NdArray => prop_oneof![
                uint,
                text,
                nil,
                arr,
                select(vec!["float16", "uint16", "Float32", "", "int", "f4", "<f4", "complex64"]).prop_map(|d| nd(
                    d,
                    &[1],
                    vec![0; 4]
                )),
                Just(entries(&[("dtype", W::Str("uint8".into())), ("shape", W::Arr(vec![W::U(1)]))])),
                Just(entries(&[
                    ("dtype", W::Str("uint8".into())),
                    ("shape", W::Arr(vec![W::I(-1)])),
                    ("data", W::Bin(vec![]))
                ])),
                Just(entries(&[("dtype", W::Str("uint8".into())), ("shape", W::U(1)), ("data", W::Bin(vec![0]))])),
                Just(entries(&[
                    ("dtype", W::Str("uint8".into())),
                    ("shape", W::Arr(vec![W::U(1)])),
                    ("data", W::U(0))
                ])),
            ]
            .boxed(),
            Kind::Space => prop_oneof![
                uint,
                text,
                nil,
                arr,
                map,
                "[a-z_]{0,12}"
                    .prop_filter("unknown type", |t| {
                        !["box", "discrete", "multi_discrete", "multi_binary", "dict", "tuple"].contains(&t.as_str())
                    })
                    .prop_map(|t| entries(&[("type", W::Str(t)), ("n", W::U(2)), ("start", W::U(0))])),
                Just(entries(&[("type", W::Str("discrete".into())), ("n", W::I(-1)), ("start", W::U(0))])),
                Just(entries(&[("type", W::Str("discrete".into())), ("start", W::U(0))])),
                Just(entries(&[
                    ("type", W::Str("box".into())),
                    ("dtype", W::Str("float16".into())),
                    ("shape", W::Arr(vec![W::U(1)])),
                    ("low", f32nd.clone()),
                    ("high", f32nd)
                ])),
                select(section_3_breakers()),
            ]
            .boxed(),
            Kind::Pair => prop_oneof![
                float.clone(),
                text,
                nil,
                vec(float, 0..2).prop_map(W::Arr),
                vec(any::<f64>().prop_map(W::F64), 3..5).prop_map(W::Arr),
                Just(W::Arr(vec![W::F64(0.0), W::Str("inf".into())])),
            ]
            .boxed(),
            Kind::Seconds => prop_oneof![text, boolean, nil, arr, map, bin, bad_seconds_w()].boxed(),
            Kind::Timeouts => prop_oneof![
                uint,
                text,
                nil,
                arr,
                Just(entries(&[("reset_s", W::F64(1.0))])),
                Just(entries(&[("reset_s", W::Str("10".into())), ("step_s", W::F64(1.0))])),
                bad_seconds_w().prop_map(|r| entries(&[("reset_s", r), ("step_s", W::F64(1.0))])),
                bad_seconds_w().prop_map(|s| entries(&[("reset_s", W::F64(1.0)), ("step_s", s)])),
            ]
            .boxed(),
            Kind::Constraints => prop_oneof![
                uint,
                text,
                nil,
                map,
                arr,
                Just(W::Arr(vec![entries(&[("type", W::Str("sphere".into())), ("obs_key", W::Str("q".into()))])])),
                Just(W::Arr(vec![entries(&[("type", W::Str("joint_box".into())), ("obs_key", W::Str("q".into()))])])),
            ]
            .boxed(),
        }
    }
}

/// A valid duration in seconds (§4, §7): finite and >= 0, zero and huge ones included.
fn seconds() -> impl Strategy<Value = f64> {
    prop_oneof![Just(0.0), 0.0..100.0, any::<f64>().prop_map(f64::abs).prop_filter("finite", |s| s.is_finite())]
}

/// [`seconds`] on the wire, also as a float 32.
fn seconds_w() -> impl Strategy<Value = W> {
    let f32s = any::<f32>().prop_map(f32::abs).prop_filter("finite", |s| s.is_finite());
    prop_oneof![seconds().prop_map(W::F64), f32s.prop_map(W::F32)]
}

/// A float that is no duration: negative, NaN or infinite.
fn bad_seconds_w() -> impl Strategy<Value = W> {
    let negative = any::<f64>().prop_map(|s| -s.abs()).prop_filter("negative", |s| *s < 0.0);
    prop_oneof![
        negative.prop_map(W::F64),
        select(vec![f64::NAN, f64::INFINITY, f64::NEG_INFINITY]).prop_map(W::F64),
        select(vec![f32::NAN, f32::INFINITY, -1.0]).prop_map(W::F32),
    ]
}

/// Spaces of a known type and well-typed fields that break a rule of §3, bare and nested.
fn section_3_breakers() -> Vec<W> {
    let typed = |t: &str, kv: &[(&str, W)]| {
        let mut m = vec![("type".to_string(), W::Str(t.into()))];
        m.extend(kv.iter().map(|(k, v)| (k.to_string(), v.clone())));
        W::Map(m)
    };
    let f32s = |v: &[f32]| nd("float32", &[v.len() as u64], v.iter().flat_map(|x| x.to_le_bytes()).collect());
    let i64s = |v: &[i64]| nd("int64", &[v.len() as u64], v.iter().flat_map(|x| x.to_le_bytes()).collect());
    let boxed = |dtype: &str, shape: &[u64], low: W, high: W| {
        let shape = W::Arr(shape.iter().map(|&d| W::U(d)).collect());
        typed("box", &[("dtype", W::Str(dtype.into())), ("shape", shape), ("low", low), ("high", high)])
    };
    let bare = vec![
        typed("discrete", &[("n", W::U(0)), ("start", W::I(-3))]),
        boxed("float32", &[2], f32s(&[0.0, 1.0]), f32s(&[1.0, 0.5])),
        boxed("float32", &[2], f32s(&[0.0, f32::NAN]), f32s(&[1.0, 1.0])),
        boxed("float32", &[2], f32s(&[0.0, 0.0]), f32s(&[1.0, 1.0, 1.0])),
        boxed("float64", &[2], f32s(&[0.0, 0.0]), f32s(&[1.0, 1.0])),
        // Compared as int64: through f64 both bounds would round to 2^62.
        boxed("int64", &[1], i64s(&[(1 << 62) + 1]), i64s(&[1 << 62])),
        typed("multi_discrete", &[("nvec", i64s(&[2, 0])), ("start", i64s(&[0, 0]))]),
        typed("multi_discrete", &[("nvec", i64s(&[2, -1])), ("start", i64s(&[0, 0]))]),
        typed("multi_discrete", &[("nvec", i64s(&[2, 2])), ("start", i64s(&[0]))]),
        typed("multi_discrete", &[("nvec", f32s(&[2.0])), ("start", f32s(&[0.0]))]),
        typed("multi_binary", &[("shape", W::Arr(vec![W::U(1 << 32), W::U(1 << 32)]))]),
    ];
    let nested = bare.iter().flat_map(|s| {
        let ok = typed("discrete", &[("n", W::U(2)), ("start", W::U(0))]);
        [
            typed("tuple", &[("spaces", W::Arr(vec![ok.clone(), s.clone()]))]),
            typed("dict", &[("spaces", W::Map(vec![("ka".into(), ok), ("kb".into(), s.clone())]))]),
        ]
    });
    let nested: Vec<W> = nested.collect();
    bare.into_iter().chain(nested).collect()
}

type Fields = &'static [(&'static str, Kind)];

/// Every reply the agent decodes, with its fields in canonical order (PROTOCOL.md §4–§7).
const MESSAGES: [(&str, Fields, Decoder); 8] = [
    (
        "EnvSpec",
        &[
            ("v", Kind::U64),
            ("boot", Kind::Str),
            ("name", Kind::Str),
            ("observation_space", Kind::Space),
            ("action_space", Kind::Space),
            ("reward_range", Kind::Pair),
            ("max_episode_steps", Kind::OptU64),
            ("render_fps", Kind::OptF64),
            ("clip_actions", Kind::Bool),
            ("timeouts", Kind::Timeouts),
            ("metadata", Kind::Map),
            ("constraints", Kind::Constraints),
        ],
        dec::<EnvSpec>,
    ),
    (
        "Status",
        &[
            ("boot", Kind::Str),
            ("holder", Kind::OptStr),
            ("episode", Kind::OptU64),
            ("t", Kind::OptU64),
            ("busy", Kind::Bool),
        ],
        dec::<Status>,
    ),
    ("AcquireReply", &[("lease", Kind::Str), ("ttl_s", Kind::Seconds)], dec::<AcquireReply>),
    (
        "ResetReply",
        &[("episode", Kind::U64), ("t", Kind::U64), ("obs", Kind::Value), ("info", Kind::Map)],
        dec::<ResetReply>,
    ),
    (
        "StepReply",
        &[
            ("episode", Kind::U64),
            ("t", Kind::U64),
            ("obs", Kind::Value),
            ("reward", Kind::F64),
            ("terminated", Kind::Bool),
            ("truncated", Kind::Bool),
            ("info", Kind::Map),
        ],
        dec::<StepReply>,
    ),
    ("RenderReply", &[("frame", Kind::NdArray)], dec::<RenderReply>),
    ("ReleaseReply", &[], dec::<ReleaseReply>),
    ("ErrorReply", &[("code", Kind::Str), ("message", Kind::Str)], dec::<ErrorReply>),
];

#[derive(Clone, Copy, Debug, PartialEq)]
enum Fate {
    Valid,
    Missing,
    Wrong,
}

/// A message's map with each field valid, missing or mistyped, plus unknown fields, shuffled.
fn message(i: usize) -> impl Strategy<Value = (usize, Vec<(String, W)>, Vec<Fate>)> {
    let fields: Vec<_> = MESSAGES[i]
        .1
        .iter()
        .map(|&(name, kind)| {
            prop_oneof![
                16 => kind.valid().prop_map(|w| (Fate::Valid, Some(w))),
                1 => Just((Fate::Missing, None)),
                1 => kind.wrong().prop_map(|w| (Fate::Wrong, Some(w))),
            ]
            .prop_map(move |(fate, w)| (fate, w.map(|w| (name.to_string(), w))))
        })
        .collect();
    let unknown = vec(("zz_[a-z]{0,4}", any_w()), 0..3);
    (fields, unknown).prop_flat_map(move |(fields, unknown)| {
        let fates: Vec<Fate> = fields.iter().map(|f| f.0).collect();
        let mut kv: Vec<(String, W)> = fields.into_iter().filter_map(|f| f.1).collect();
        kv.extend(unknown);
        (Just(i), Just(kv).prop_shuffle(), Just(fates))
    })
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn structured_replies_decode_as_the_spec_says(
        (i, kv, fates) in (0..MESSAGES.len()).prop_flat_map(message),
    ) {
        let (name, fields, d) = MESSAGES[i];
        let bytes = bytes_of(&W::Map(kv));
        let ok = fields.iter().zip(&fates).all(|((_, k), f)| *f == Fate::Valid || (*f == Fate::Missing && k.optional()));
        probe(name, d, &bytes);
        let typed = d(&bytes);
        prop_assert_eq!(typed.is_ok(), ok, "{} with fields {:?}: {:02x?}", name, fates, bytes);
        if let Err(err) = typed {
            prop_assert!(err.contains(name), "the error names the message type: {}", err);
            // A missing field is named (serde reports mistyped values without the field's name).
            if !fates.contains(&Fate::Wrong) {
                let named = fields
                    .iter()
                    .zip(&fates)
                    .any(|((f, _), fate)| *fate == Fate::Missing && err.contains(&format!("missing field `{f}`")));
                prop_assert!(named, "the error names a missing field: {}", err);
            }
        }
    }

    /// §2: `len(data) = prod(shape) × itemsize`, for any claimed shape, also one whose product
    /// overflows 64 bits: a generic Value holding such an ndarray must be refused.
    #[test]
    fn value_ndarray_data_must_match_any_claimed_shape((array, ok) in claimed_ndarray()) {
        let bytes = bytes_of(&entries(&[("a", array)]));
        probe("Value", dec::<Value>, &bytes);
        prop_assert_eq!(decode::<Value>(&bytes).is_ok(), ok, "Value {:02x?}", bytes);
    }

    /// The same for a typed ndarray field (the render frame).
    #[test]
    fn typed_ndarray_data_must_match_any_claimed_shape((array, ok) in claimed_ndarray()) {
        let bytes = bytes_of(&entries(&[("frame", array)]));
        probe("RenderReply", dec::<RenderReply>, &bytes);
        prop_assert_eq!(decode::<RenderReply>(&bytes).is_ok(), ok, "RenderReply {:02x?}", bytes);
    }
}

/// An ndarray map with any shape (small, huge, overflowing) and little data, and whether the
/// spec makes it valid.
fn claimed_ndarray() -> impl Strategy<Value = (W, bool)> {
    let dim = prop_oneof![0u64..5, any::<u64>(), select(vec![1u64 << 32, 1 << 61, 1 << 63])];
    (select(DType::ALL.to_vec()), vec(dim, 0..4), vec(any::<u8>(), 0..48)).prop_map(|(dtype, shape, data)| {
        // Exact: a zero dimension makes the product 0 even after others that overflow together.
        let want = match shape.contains(&0) {
            true => Some(0),
            false => shape.iter().try_fold(dtype.itemsize() as u128, |n, &d| n.checked_mul(d as u128)),
        };
        let ok = want == Some(data.len() as u128);
        (nd(dtype.name(), &shape, data), ok)
    })
}

// ---- Property 3: valid replies round-trip.

fn value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Nil),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::int),
        any::<u64>().prop_map(Value::UInt),
        any::<f64>().prop_map(Value::Float),
        "\\PC{0,6}".prop_map(Value::Str),
        vec(any::<u8>(), 0..6).prop_map(Value::Bin),
        ndarray().prop_map(Value::NdArray),
    ];
    leaf.prop_recursive(3, 24, 4, |inner| {
        prop_oneof![vec(inner.clone(), 0..4).prop_map(Value::Array), map_of(inner).prop_map(Value::Map)]
    })
}

/// A map; exactly `{dtype, shape, data}` is left out, since such a map is read as an ndarray.
fn map_of(v: impl Strategy<Value = Value>) -> impl Strategy<Value = Map> {
    vec(("[a-z]{1,5}|dtype|shape|data", v), 0..4)
        .prop_map(|kv| kv.into_iter().collect::<Map>())
        .prop_filter("ndarray-shaped", |m| {
            !(m.len() == 3 && ["dtype", "shape", "data"].iter().all(|k| m.contains_key(*k)))
        })
}

/// One element of a box's bounds of `dtype`, little-endian: §3 wants `low <= high` and no NaN
/// (±inf allowed).
fn bound_pair(dtype: DType) -> BoxedStrategy<(Vec<u8>, Vec<u8>)> {
    // Two values, NaN made +inf, the smaller one low.
    macro_rules! sorted {
        ($t:ty, $fix:expr) => {
            any::<($t, $t)>()
                .prop_map(|(a, b)| {
                    let (a, b): ($t, $t) = ($fix(a), $fix(b));
                    let (l, h) = if b < a { (b, a) } else { (a, b) };
                    (l.to_le_bytes().to_vec(), h.to_le_bytes().to_vec())
                })
                .boxed()
        };
    }
    match dtype {
        DType::U8 => sorted!(u8, std::convert::identity),
        DType::I8 => sorted!(i8, std::convert::identity),
        DType::I32 => sorted!(i32, std::convert::identity),
        DType::I64 => sorted!(i64, std::convert::identity),
        DType::F32 => sorted!(f32, |x: f32| if x.is_nan() { f32::INFINITY } else { x }),
        DType::F64 => sorted!(f64, |x: f64| if x.is_nan() { f64::INFINITY } else { x }),
        DType::Bool => (0..2u8, 0..2u8).prop_map(|(a, b)| (vec![a.min(b)], vec![a.max(b)])).boxed(),
    }
}

fn space() -> impl Strategy<Value = Space> {
    let shape = || vec(0u64..4, 0..3);
    let len = |s: &[u64]| s.iter().product::<u64>() as usize;
    let leaf = prop_oneof![
        (select(DType::ALL.to_vec()), shape()).prop_flat_map(move |(dtype, shape)| {
            vec(bound_pair(dtype), len(&shape)).prop_map(move |pairs| {
                let (low, high): (Vec<_>, Vec<_>) = pairs.into_iter().unzip();
                let array = |data: Vec<Vec<u8>>| NdArray { dtype, shape: shape.clone(), data: data.concat() };
                Space::Box { dtype, shape: shape.clone(), low: array(low), high: array(high) }
            })
        }),
        (1u64.., any::<i64>()).prop_map(|(n, start)| Space::Discrete { n, start }),
        // §3 (as Gymnasium): every count is at least 1.
        shape().prop_flat_map(move |s| (vec(1i64.., len(&s)), nd_of(DType::I64, s))).prop_map(|(counts, start)| {
            let dims: Vec<usize> = start.shape.iter().map(|&d| d as usize).collect();
            Space::MultiDiscrete { nvec: NdArray::from_i64(&dims, &counts), start }
        }),
        shape().prop_map(|shape| Space::MultiBinary { shape }),
    ];
    leaf.prop_recursive(3, 12, 3, |inner| {
        prop_oneof![
            vec(("[a-z]{1,4}", inner.clone()), 0..3).prop_map(|kv| Space::Dict { spaces: kv.into_iter().collect() }),
            vec(inner, 0..3).prop_map(|spaces| Space::Tuple { spaces }),
        ]
    })
}

fn constraint() -> impl Strategy<Value = Constraint> {
    use proptest::array::uniform3;
    let f3 = || uniform3(any::<f64>());
    let link = (select(vec![LinkKind::Fixed, LinkKind::Revolute]), f3(), f3(), proptest::option::of(f3()))
        .prop_map(|(kind, origin_xyz, origin_rpy, axis)| Link { kind, origin_xyz, origin_rpy, axis });
    prop_oneof![
        ("[a-z]{1,6}", vec(any::<f64>(), 0..4), vec(any::<f64>(), 0..4), any::<bool>()).prop_map(
            |(obs_key, lower, upper, action_integrates)| Constraint::JointBox {
                obs_key,
                lower,
                upper,
                action_integrates
            }
        ),
        ("[a-z]{1,6}", vec(link, 0..4), (f3(), f3()), f3(), f3(), proptest::option::of((f3(), f3()))).prop_map(
            |(obs_key, chain, (xyz, rpy), lower, upper, hard)| Constraint::EeBox {
                obs_key,
                chain,
                tool: Tool { origin_xyz: xyz, origin_rpy: rpy },
                lower,
                upper,
                hard_lower: hard.map(|h| h.0),
                hard_upper: hard.map(|h| h.1),
            }
        ),
    ]
}

fn spec() -> impl Strategy<Value = EnvSpec> {
    (
        (any::<u64>(), "[0-9a-f]{32}", "\\PC{0,12}", space(), space(), any::<[f64; 2]>()),
        (any::<Option<u64>>(), any::<Option<f64>>(), any::<bool>(), (seconds(), seconds())),
        (map_of(value()), vec(constraint(), 0..3)),
    )
        .prop_map(
            |(
                (v, boot, name, observation_space, action_space, reward_range),
                (steps, fps, clip, t),
                (metadata, constraints),
            )| {
                EnvSpec {
                    v,
                    boot,
                    name,
                    observation_space,
                    action_space,
                    reward_range,
                    max_episode_steps: steps,
                    render_fps: fps,
                    clip_actions: clip,
                    timeouts: Timeouts { reset_s: t.0, step_s: t.1 },
                    metadata,
                    constraints,
                }
            },
        )
}

/// Encodes, decodes back equal (compared through `Debug`, so NaN equals NaN and -0 differs from
/// 0), re-encodes to the same bytes, and the generic Value re-encodes them unchanged too.
fn roundtrip<T: Serialize + DeserializeOwned + std::fmt::Debug>(x: &T) -> Result<(), TestCaseError> {
    let bytes = rmp_serde::to_vec_named(x).unwrap();
    prop_assert_eq!(&encode(x), &bytes);
    let back: T = decode(&bytes).map_err(|e| TestCaseError::fail(e.to_string()))?;
    prop_assert_eq!(format!("{back:?}"), format!("{x:?}"));
    prop_assert_eq!(&encode(&back), &bytes);
    let generic: Value = decode(&bytes).map_err(|e| TestCaseError::fail(e.to_string()))?;
    prop_assert_eq!(&encode(&generic), &bytes);
    Ok(())
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn spec_roundtrips(s in spec()) {
        roundtrip(&s)?;
    }

    #[test]
    fn small_replies_roundtrip(
        status in ("\\PC{0,8}", proptest::option::of("\\PC{0,8}"), any::<Option<u64>>(), any::<Option<u64>>(), any::<bool>()),
        acquire in ("\\PC{0,8}", seconds()),
        error in ("[a-z_]{0,16}", "\\PC{0,16}"),
    ) {
        let (boot, holder, episode, t, busy) = status;
        roundtrip(&Status { boot, holder, episode, t, busy })?;
        roundtrip(&AcquireReply { lease: acquire.0, ttl_s: acquire.1 })?;
        roundtrip(&ErrorReply { code: error.0, message: error.1 })?;
        roundtrip(&ReleaseReply {})?;
    }

    #[test]
    fn reset_step_and_render_replies_roundtrip(
        (episode, t) in any::<(u64, u64)>(),
        obs in value(),
        info in map_of(value()),
        reward in any::<f64>(),
        (terminated, truncated) in any::<(bool, bool)>(),
        frame in ndarray(),
    ) {
        roundtrip(&ResetReply { episode, t, obs: obs.clone(), info: info.clone() })?;
        roundtrip(&StepReply { episode, t, obs, reward, terminated, truncated, info })?;
        roundtrip(&RenderReply { frame })?;
    }

    #[test]
    fn values_roundtrip(v in value()) {
        roundtrip(&v)?;
    }
}

// ---- Cases the properties found, kept as tests.

/// A shape whose product wraps 64 bits must not pass for one that fits no data (§2).
#[test]
fn an_ndarray_whose_shape_product_overflows_is_refused() {
    let shapes = [("uint8", vec![1u64 << 32, 1 << 32]), ("float64", vec![1 << 61]), ("int32", vec![1 << 62])];
    for (dtype, shape) in &shapes {
        let bytes = bytes_of(&entries(&[("a", nd(dtype, shape, vec![]))]));
        let err = decode::<Value>(&bytes).expect_err("an ndarray with no data for an overflowing shape decoded");
        assert!(err.to_string().contains("overflows"), "the error says why: {err}");
    }
}

/// Every typed ndarray field checks its data length, as a generic Value does (§2).
#[test]
fn typed_ndarray_fields_check_the_data_length() {
    let short = nd("uint8", &[2, 2, 3], vec![0; 2]);
    let shape = W::Arr(vec![W::U(2), W::U(2), W::U(3)]);
    let cases = [
        ("RenderReply", bytes_of(&entries(&[("frame", short.clone())]))),
        (
            "Space",
            bytes_of(&entries(&[
                ("type", W::Str("box".into())),
                ("dtype", W::Str("uint8".into())),
                ("shape", shape),
                ("low", short.clone()),
                ("high", short.clone()),
            ])),
        ),
        (
            "Space",
            bytes_of(&entries(&[
                ("type", W::Str("multi_discrete".into())),
                ("nvec", nd("int64", &[2], vec![1; 3])),
                ("start", nd("int64", &[2], vec![])),
            ])),
        ),
    ];
    assert!(decode::<Value>(&bytes_of(&short)).is_err(), "the generic Value refuses the short ndarray");
    for (kind, bytes) in &cases {
        let err = decoder(kind)(bytes).expect_err("decoded with data not matching the shape");
        assert!(err.contains("bytes, got"), "{kind}: the error says the length is wrong: {err}");
    }
}

/// Spaces breaking §3 are refused, naming the rule: `n: 0` made `Space::sample` panic, and
/// mismatched box bounds built actions of the wrong length.
#[test]
fn spaces_breaking_section_3_are_refused() {
    let f32x2 = nd("float32", &[2], vec![0; 8]);
    let boxed = |dtype: &str, low: W| {
        bytes_of(&entries(&[
            ("type", W::Str("box".into())),
            ("dtype", W::Str(dtype.into())),
            ("shape", W::Arr(vec![W::U(3)])),
            ("low", low.clone()),
            ("high", low),
        ]))
    };
    let cases = [
        bytes_of(&entries(&[("type", W::Str("discrete".into())), ("n", W::U(0)), ("start", W::U(0))])),
        boxed("float32", f32x2),
        boxed("float64", nd("float32", &[3], vec![0; 12])),
    ];
    let more = section_3_breakers().iter().map(bytes_of).collect::<Vec<_>>();
    for bytes in cases.iter().chain(&more) {
        match decode::<Space>(bytes) {
            Err(EnvError::Decode(e)) => assert!(e.contains("§3") || e.contains("fit in memory"), "names the rule: {e}"),
            other => panic!("a space against §3 gave {other:?}: {bytes:02x?}"),
        }
    }
}

/// §4, §7: the client turns `timeouts.*` and `ttl_s` into waits, and a negative, NaN or infinite
/// one made `Duration::from_secs_f64` panic; they are refused naming the field, 0 is accepted.
#[test]
fn negative_or_non_finite_timeouts_and_ttl_are_refused() {
    let spec = |reset_s: f64, step_s: f64| {
        encode(&EnvSpec {
            v: 1,
            boot: "0".repeat(32),
            name: "e".into(),
            observation_space: Space::Discrete { n: 2, start: 0 },
            action_space: Space::Discrete { n: 2, start: 0 },
            reward_range: [f64::NEG_INFINITY, f64::INFINITY],
            max_episode_steps: None,
            render_fps: None,
            clip_actions: false,
            timeouts: Timeouts { reset_s, step_s },
            metadata: Map::new(),
            constraints: vec![],
        })
    };
    let acquire = |ttl_s: f64| encode(&AcquireReply { lease: "l".into(), ttl_s });
    for bad in [-1.0, -f64::MIN_POSITIVE, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        for (field, decoded) in [
            ("timeouts.reset_s", dec::<EnvSpec>(&spec(bad, 1.0))),
            ("timeouts.step_s", dec::<EnvSpec>(&spec(1.0, bad))),
            ("ttl_s", dec::<AcquireReply>(&acquire(bad))),
        ] {
            let err = decoded.expect_err("a timeout that is no duration decoded");
            assert!(err.contains(&format!("{field} = ")), "the error names {field}: {err}");
        }
    }
    for ok in [0.0, 1e-9, 15.0, 1e300] {
        assert!(decode::<EnvSpec>(&spec(ok, ok)).is_ok(), "timeouts of {ok} s");
        assert!(decode::<AcquireReply>(&acquire(ok)).is_ok(), "ttl_s of {ok} s");
    }
}
