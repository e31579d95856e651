//! Cases the properties found, kept as tests: overflowing ndarray shapes, typed ndarray fields'
//! data lengths, spaces against §3, and timeouts that are no duration.

use agent::env::*;

use crate::wire::{bytes_of, entries, nd, section_3_breakers, W};
use crate::{dec, decoder};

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
