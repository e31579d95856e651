//! Property 2: structured replies with valid, missing, mistyped and unknown fields decode as the
//! spec says (PROTOCOL.md §4–§7), and an ndarray's data must match any shape it claims (§2).

use agent::env::*;
use proptest::collection::vec;
use proptest::prelude::*;
use proptest::sample::select;

use crate::roundtrip::{constraint, seconds, space};
use crate::wire::{any_w, bad_nd, bytes_of, entries, nd, ndarray, section_3_breakers, W};
use crate::{config, dec, probe, Decoder};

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
