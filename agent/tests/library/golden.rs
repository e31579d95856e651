//! Every golden vector in `schemas/golden` decodes into its typed message, re-encodes byte for
//! byte, and means what its JSON file says.

use std::path::PathBuf;

use agent::env::*;
use serde::de::DeserializeOwned;
use serde::Serialize;

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../schemas/golden")
}

fn roundtrip<T: Serialize + DeserializeOwned>(bytes: &[u8]) -> Vec<u8> {
    encode(&decode::<T>(bytes).unwrap_or_else(|e| panic!("{e}")))
}

fn reencode(kind: &str, bytes: &[u8]) -> Vec<u8> {
    match kind {
        "SpecRequest" | "StatusRequest" | "RenderRequest" => roundtrip::<VersionOnly>(bytes),
        "EnvSpec" => roundtrip::<EnvSpec>(bytes),
        "Status" => roundtrip::<Status>(bytes),
        "AcquireRequest" => roundtrip::<AcquireRequest>(bytes),
        "AcquireReply" => roundtrip::<AcquireReply>(bytes),
        "ResetRequest" => roundtrip::<ResetRequest>(bytes),
        "ResetReply" => roundtrip::<ResetReply>(bytes),
        "StepRequest" => roundtrip::<StepRequest>(bytes),
        "StepReply" => roundtrip::<StepReply>(bytes),
        "RenderReply" => roundtrip::<RenderReply>(bytes),
        "ReleaseRequest" => roundtrip::<ReleaseRequest>(bytes),
        "ReleaseReply" => roundtrip::<ReleaseReply>(bytes),
        "StepBatchRequest" => roundtrip::<StepBatchRequest>(bytes),
        "StepBatchReply" => roundtrip::<StepBatchReply>(bytes),
        "Error" => roundtrip::<ErrorReply>(bytes),
        other => panic!("index.json names unknown message type {other}"),
    }
}

fn index() -> Vec<(String, String)> {
    let text = std::fs::read_to_string(golden_dir().join("index.json")).unwrap();
    let map: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&text).unwrap();
    map.into_iter().map(|(k, v)| (k, v.as_str().unwrap().to_owned())).collect()
}

#[test]
fn every_vector_reencodes_byte_identically() {
    let vectors = index();
    assert!(vectors.len() >= 30, "expected the full golden set, found {}", vectors.len());
    for (name, kind) in vectors {
        let bytes = std::fs::read(golden_dir().join(format!("{name}.msgpack"))).unwrap();
        assert_eq!(reencode(&kind, &bytes), bytes, "{name} ({kind}) does not re-encode byte-identically");
    }
}

#[test]
fn every_vector_means_its_json() {
    for (name, _) in index() {
        let bytes = std::fs::read(golden_dir().join(format!("{name}.msgpack"))).unwrap();
        let value: Value = decode(&bytes).unwrap();
        let text = std::fs::read_to_string(golden_dir().join(format!("{name}.json"))).unwrap();
        let meaning: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(value.to_json(), meaning, "{name}: decoded value differs from its JSON meaning");
        // The generic value re-encodes canonically too (key order kept, ints smallest, floats f64).
        assert_eq!(encode(&value), bytes, "{name}: generic Value does not re-encode byte-identically");
    }
}

#[test]
fn every_error_code_has_a_vector_and_maps_to_its_variant() {
    for code in ErrorCode::ALL {
        let bytes = std::fs::read(golden_dir().join(format!("error_{}.msgpack", code.name()))).unwrap();
        let reply: ErrorReply = decode(&bytes).unwrap();
        assert_eq!(ErrorCode::from_name(&reply.code), Some(code));
    }
}

#[test]
fn the_spec_vector_decodes_to_the_values_it_states() {
    let bytes = std::fs::read(golden_dir().join("spec_dict_box_constraints.msgpack")).unwrap();
    let spec: EnvSpec = decode(&bytes).unwrap();
    let Space::Box { dtype, shape, low, high } = &spec.action_space else { panic!("action space is a box") };
    assert_eq!((*dtype, shape.as_slice()), (DType::F32, &[2u64][..]));
    assert_eq!((low.to_f64_vec(), high.to_f64_vec()), (vec![-1.0, -1.0], vec![1.0, 1.0]));
    assert_eq!(spec.observation_space.get("image").unwrap().box_shape(), Some(vec![4, 4, 3]));
    assert_eq!(spec.reward_range[0], f64::NEG_INFINITY);
    assert_eq!(spec.timeouts, Timeouts { reset_s: 10.0, step_s: 5.0 });
    let Constraint::EeBox { chain, tool, lower, hard_lower, hard_upper, .. } = &spec.constraints[1] else {
        panic!("second is ee_box")
    };
    assert_eq!((*hard_lower, *hard_upper), (Some([0.35, -0.8, 0.2]), Some([0.9, -0.25, 0.65])));
    assert_eq!((chain.len(), chain[0].kind, chain[0].axis), (3, LinkKind::Fixed, None));
    assert_eq!(chain[1].axis, Some([0.0, 0.0, 1.0]));
    assert_eq!((tool.origin_xyz[2], lower[0]), (0.11355, 0.45));
}

#[test]
fn decoding_tolerates_unknown_keys_reordered_keys_and_wide_encodings() {
    // {"extra": 1, "ttl_s": 2.5 as float32, "lease": "L"}: other order, unknown key, f32 scalar.
    let mut b = vec![0x83];
    b.extend([0xa5]);
    b.extend(b"extra");
    b.push(0x01);
    b.extend([0xa5]);
    b.extend(b"ttl_s");
    b.push(0xca);
    b.extend(2.5f32.to_be_bytes());
    b.extend([0xa5]);
    b.extend(b"lease");
    b.extend([0xa1, b'L']);
    let reply: AcquireReply = decode(&b).unwrap();
    assert_eq!(reply, AcquireReply { lease: "L".into(), ttl_s: 2.5 });
    // A uint64-encoded small int decodes, and re-encodes in the smallest form.
    let wide = [0x81, 0xa1, b'v', 0xcf, 0, 0, 0, 0, 0, 0, 0, 1];
    let v: VersionOnly = decode(&wide).unwrap();
    assert_eq!(encode(&v), vec![0x81, 0xa1, b'v', 0x01]);
}

#[test]
fn an_ndarray_whose_data_does_not_match_its_shape_is_refused() {
    let bad = NdArray { dtype: DType::F32, shape: vec![3], data: vec![0; 8] };
    let bytes = encode(&Value::Map(Map::from_iter([("a".to_owned(), Value::NdArray(bad))])));
    let err = decode::<Value>(&bytes).unwrap_err().to_string();
    assert!(err.contains("needs 12 bytes, got 8"), "{err}");
}
