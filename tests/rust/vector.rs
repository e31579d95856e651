//! The Rust client of a vectorised server (`serve --num-envs N`, PROTOCOL.md §9): every
//! instance stepped by one `step_batch` query, checked against the mock's closed form.

mod common;

use agent::env::{ErrorCode, VecEnv, ZenohEnv};
use common::*;

const MOCK: &str = "py_envs/Mock-v0";

#[test]
fn one_batch_steps_every_instance_as_the_closed_form_says() {
    let server = Server::start(MOCK, &unique_key("vector"), &["--num-envs", "4"]);
    let mut envs = VecEnv::connect(&server.key, server.client()).unwrap();
    assert_eq!(envs.len(), 4);
    let leases: std::collections::BTreeSet<String> = envs.acquire_all().unwrap().into_iter().map(|r| r.lease).collect();
    assert_eq!(leases.len(), 1, "one token for every instance");
    let mut models: Vec<MockModel> = (0..4)
        .map(|i| {
            let reset = envs.reset(i, Some(100 + i as u64)).unwrap();
            let model = MockModel::reset(100 + i as u64, 2, 4, 4);
            model.check_obs(&reset.obs);
            model
        })
        .collect();
    for t in 0..10u64 {
        let actions: Vec<[f32; 2]> = (0..4).map(|i| [0.1 * i as f32 - 0.1, 0.05 * t as f32 - 0.2]).collect();
        // Instance 3 sits out every other step: a batch names any subset.
        let named: Vec<usize> = (0..4).filter(|&i| i < 3 || t % 2 == 0).collect();
        let results = envs.step(named.iter().map(|&i| (i, action(&actions[i]))).collect()).unwrap();
        for (&i, result) in named.iter().zip(results) {
            let reply = result.unwrap();
            let (reward, terminated, _) = models[i].step(&actions[i]);
            models[i].check_obs(&reply.obs);
            assert_eq!((reply.reward, reply.terminated), (reward, terminated), "instance {i} at t {t}");
            assert_eq!(envs.position(i).unwrap().1, models[i].t);
        }
    }
    // Instances 0..3 hit the time limit; stepping one again is refused for it alone.
    let results = envs.step(vec![(3, action(&[0.0, 0.0]))]).unwrap();
    assert!(results[0].is_ok(), "instance 3 had taken 5 steps only");
    assert!(envs.step(vec![(0, action(&[0.0, 0.0]))]).is_err(), "the client knows instance 0 ended");
}

#[test]
fn an_item_the_server_refuses_fails_alone() {
    let server = Server::start(MOCK, &unique_key("vector-refuse"), &["--num-envs", "2"]);
    let mut envs = VecEnv::connect(&server.key, server.client()).unwrap();
    envs.acquire_all().unwrap();
    envs.reset(0, Some(1)).unwrap();
    envs.reset(1, Some(2)).unwrap();
    let results = envs.step(vec![(0, action(&[5.0, 0.0])), (1, action(&[0.5, 0.5]))]).unwrap();
    assert_eq!(results[0].as_ref().unwrap_err().code(), Some(ErrorCode::OutOfBounds));
    let mut model = MockModel::reset(2, 2, 4, 4);
    model.step(&[0.5, 0.5]);
    model.check_obs(&results[1].as_ref().unwrap().obs);
    assert_eq!(envs.position(0).unwrap().1, 0, "the refused step changed nothing");

    // Another client cannot take an instance this one holds, and a plain server is no VecEnv.
    let mut other = ZenohEnv::connect(&format!("{}/1", server.key), server.client()).unwrap();
    assert_eq!(other.acquire().unwrap_err().code(), Some(ErrorCode::LeaseHeld));
    let plain = Server::start(MOCK, &unique_key("plain"), &[]);
    let err = VecEnv::connect(&plain.key, plain.client()).err().expect("refused");
    assert!(err.to_string().contains("--num-envs"), "{err}");
}

#[test]
fn a_fleet_steps_several_servers_at_once() {
    let slow = ["--env-kwargs", r#"{"step_delay_s": 0.3}"#];
    let (a, b) =
        (Server::start(MOCK, &unique_key("fleet-a"), &slow), Server::start(MOCK, &unique_key("fleet-b"), &slow));
    let config = agent::env::ClientConfig { connect: vec![a.endpoint.clone(), b.endpoint.clone()], ..a.client() };
    let mut fleet = agent::env::Fleet::connect(&[a.key.clone(), b.key.clone()], config).unwrap();
    assert!(fleet.reset_all(&[Some(7)]).is_err(), "one seed per server");
    let resets = fleet.reset_all(&[Some(7), Some(8)]).unwrap();
    let mut models = [MockModel::reset(7, 2, 4, 4), MockModel::reset(8, 2, 4, 4)];
    for (model, reset) in models.iter().zip(&resets) {
        model.check_obs(&reset.as_ref().unwrap().obs);
    }
    let t0 = std::time::Instant::now();
    // Given out of order: results come back in the order asked.
    let results = fleet.step(vec![(1, action(&[0.2, 0.1])), (0, action(&[-0.4, 0.3]))]).unwrap();
    let took = t0.elapsed();
    models[1].step(&[0.2, 0.1]);
    models[0].step(&[-0.4, 0.3]);
    models[1].check_obs(&results[0].as_ref().unwrap().obs);
    models[0].check_obs(&results[1].as_ref().unwrap().obs);
    assert!(took < std::time::Duration::from_millis(550), "two 0.3 s steps took {took:?}: not in flight together");
    let twice = fleet.step(vec![(0, action(&[0.0, 0.0])), (0, action(&[0.0, 0.0]))]);
    assert!(twice.is_err(), "a server named twice in one step is refused");
}

#[test]
fn a_fleet_with_a_missing_server_fails_in_time() {
    let a = Server::start(MOCK, &unique_key("fleet-only"), &[]);
    let config = agent::env::ClientConfig { connect_timeout: std::time::Duration::from_secs(1), ..a.client() };
    let t0 = std::time::Instant::now();
    let missing = format!("{}-missing", a.key);
    let err = agent::env::Fleet::connect(&[a.key.clone(), missing.clone()], config.clone()).err().expect("refused");
    assert!(matches!(&err, agent::env::EnvError::NotFound { prefix, .. } if *prefix == missing), "{err}");
    assert!(t0.elapsed() < std::time::Duration::from_secs(15), "took {:?}", t0.elapsed());
    let bad = agent::env::Fleet::connect(&[a.key.clone(), "rlenv/*".into()], config).err().expect("refused");
    assert!(matches!(bad, agent::env::EnvError::Config(_)), "{bad}");
}
