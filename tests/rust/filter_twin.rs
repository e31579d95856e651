//! The served Baxter twin's constraints in Rust: its spec parses into the URDF arm of docs/BAXTER.md, the Rust
//! forward kinematics agrees with the env's own `info.hand_xyz`, and the safety filter keeps an
//! explorer that pushes out of the workspace from ever leaving it (a workspace exit, which would
//! end the episode).

mod common;

use agent::env::{encode_f64, DType, Map, Value, ZenohEnv};
use agent::kinematics::{EeBox, JointBox};
use agent::safety::SafetyFilter;
use common::*;

const TWIN: &str = "py_envs/BaxterInsertionTwin-v0";
const MEAN_POSE: [f64; 6] = [0.48, -1.23, -0.15, 1.42, 0.025, 1.35];

fn hand_xyz(info: &Map) -> [f64; 3] {
    let v = info.get("hand_xyz").and_then(Value::as_ndarray).expect("info.hand_xyz is an ndarray").to_f64_vec();
    [v[0], v[1], v[2]]
}

fn assert_same_hand(rust: [f64; 3], env: [f64; 3], what: &str) {
    let err = (0..3).fold(0.0f64, |m, i| m.max((rust[i] - env[i]).abs()));
    assert!(err < 1e-9, "{what}: Rust {rust:?} vs env {env:?} ({err:.2e} m)");
}

#[test]
fn the_twins_chain_is_the_urdf_arm_and_the_filter_keeps_a_pushing_explorer_inside() {
    let server = Server::start(TWIN, &unique_key("filter-twin"), &[]);
    let mut env = ZenohEnv::connect(&server.key, server.client()).unwrap();
    let spec = env.spec().clone();
    let joints = JointBox::from_spec(&spec).unwrap().expect("the twin serves a joint_box");
    assert!(joints.action_integrates && joints.len() == 6 && joints.obs_key == "joints");
    let ee = EeBox::from_spec(&spec).unwrap().expect("the twin serves an ee_box");
    assert_eq!(ee.chain.dof(), 6);
    let mean = ee.position(&MEAN_POSE);
    for (got, facts) in mean.iter().zip([0.637, -0.516, 0.412]) {
        assert!((got - facts).abs() < 1e-3, "hand at the mean pose {mean:?}, docs/BAXTER.md (0.637, −0.516, 0.412)");
    }

    let mut filter = SafetyFilter::from_spec(&spec).unwrap().expect("joint deltas with a joint_box make a filter");
    let options: Map = [("start_pose".to_string(), Value::Array(MEAN_POSE.map(Value::Float).to_vec()))].into();
    let reset = env.reset_with(Some(0), options).unwrap();
    let mut q = filter.joints_of(&reset.obs).expect("obs.joints");
    assert_same_hand(ee.position(&q), hand_xyz(&reset.info), "after reset");
    // An explorer that always pushes the hand up, at a corner of the action box: it reaches the
    // box's top (7.8 cm above) within a few steps and keeps pushing.
    let mut steps = 0;
    loop {
        let (_, rows) = ee.chain.jacobian(&q);
        let proposal: Vec<f64> = rows[2].iter().map(|d| 0.05 * d.signum()).collect();
        let out = filter.filter(&q, &proposal);
        assert!(!out.fell_back || out.action.iter().all(|v| *v == 0.0));
        let reply = env.step(Value::NdArray(encode_f64(DType::F32, &[6], &out.action))).unwrap();
        steps += 1;
        assert_ne!(reply.termination(), Some("workspace"), "step {steps}: {:?}", reply.info.get("violation"));
        q = filter.joints_of(&reply.obs).unwrap();
        assert_same_hand(ee.position(&q), hand_xyz(&reply.info), &format!("step {steps}"));
        if reply.terminated || reply.truncated {
            break;
        }
    }
    assert_eq!(steps, 20, "the episode runs to its time limit");
    let stats = filter.stats();
    assert!(stats.interventions >= 10, "the box's top binds for most of the episode: {stats:?}");
    let z = ee.position(&q)[2];
    println!("{stats:?}; hand at the end {:?}", ee.position(&q));
    assert!(z > ee.upper[2] - 0.01, "the hand ends at the top of the box, z = {z}");
}
