//! Property 3: valid replies, spaces, specs and values round-trip, with the strategies that
//! generate them (PROTOCOL.md §2–§7).

use agent::env::*;
use proptest::collection::vec;
use proptest::prelude::*;
use proptest::sample::select;
use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::config;
use crate::wire::{nd_of, ndarray};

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

pub(crate) fn space() -> impl Strategy<Value = Space> {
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

pub(crate) fn constraint() -> impl Strategy<Value = Constraint> {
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

/// A valid duration in seconds (§4, §7): finite and >= 0, zero and huge ones included.
pub(crate) fn seconds() -> impl Strategy<Value = f64> {
    prop_oneof![Just(0.0), 0.0..100.0, any::<f64>().prop_map(f64::abs).prop_filter("finite", |s| s.is_finite())]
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
