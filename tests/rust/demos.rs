//! Demonstrations recorded by the Python server train the Rust embedding.

mod common;

use agent::embedding::{self, Demonstrations, EmbeddingConfig, Tcn};
use agent::env::record::Recording;
use agent::env::{random_hex, ZenohEnv};
use candle_core::Device;
use common::*;

#[test]
fn the_embedding_trains_on_episodes_the_server_recorded() {
    let dir = std::env::temp_dir().join(format!("rlenv-demos-{}", random_hex(8)));
    let dir_arg = dir.to_str().unwrap().to_owned();
    let kwargs = r#"{"image_shape": [16, 16]}"#;
    let mut server =
        Server::start("py_envs/Mock-v0", &unique_key("demos"), &["--record", &dir_arg, "--env-kwargs", kwargs]);
    let mut env = ZenohEnv::connect(&server.key, server.client()).unwrap();
    for seed in 0..4 {
        env.reset(Some(seed)).unwrap();
        for k in 0..10 {
            let a = (k as f32 * 0.3 + seed as f32).sin() * 0.5;
            env.step(action(&[a, -a])).unwrap();
        }
    }
    drop(env);
    assert_eq!(server.terminate(), Some(0));
    let recs: Vec<Recording> = Recording::list(&dir).unwrap().iter().map(|p| Recording::open(p).unwrap()).collect();
    assert_eq!(recs.len(), 4);
    let demos = Demonstrations::from_recordings(&recs, Some("image")).unwrap();
    assert_eq!((demos.size(), demos.frames()), ([16, 16], 44));
    assert!(Demonstrations::from_recordings(&recs, Some("vec")).is_err(), "a float vector is not an image");
    let cfg = EmbeddingConfig { image: [16, 16], channels: 8, ..EmbeddingConfig::default() };
    let mut tcn = Tcn::new(cfg, 0, &Device::Cpu).unwrap();
    let mut losses = Vec::new();
    embedding::train(&mut tcn, &demos, 300, 8, 1, |_, l| losses.push(l.ae + l.contr)).unwrap();
    let first: f32 = losses[..10].iter().sum::<f32>() / 10.0;
    let last: f32 = losses[290..].iter().sum::<f32>() / 10.0;
    assert!(last < 0.9 * first, "loss {first:.3} → {last:.3}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn vector_demonstrations_seed_the_replay_buffer_without_an_embedding() {
    let dir = std::env::temp_dir().join(format!("rlenv-vecdemos-{}", random_hex(8)));
    let dir_arg = dir.to_str().unwrap().to_owned();
    let mut recorder = Server::start("py_envs/Mock-v0", &unique_key("vecdemos"), &["--record", &dir_arg]);
    let mut env = ZenohEnv::connect(&recorder.key, recorder.client()).unwrap();
    // Seeds 5 and 7 with a = −x/2 (x = 0 after one step: successes), seed 6 pushed to x = 0.6 (fails).
    let policy = |seed: u64, x: &[f64]| -> Vec<f32> {
        match seed {
            6 => vec![0.3, -0.3],
            _ => x.iter().map(|v| (-v / 2.0) as f32).collect(),
        }
    };
    for seed in 5..8u64 {
        env.reset(Some(seed)).unwrap();
        let mut m = MockModel::reset(seed, 2, 4, 4);
        for _ in 0..10 {
            let a = policy(seed, &m.x);
            m.step(&a);
            env.step(action(&a)).unwrap();
        }
    }
    drop(env);
    assert_eq!(recorder.terminate(), Some(0));
    let server = Server::start("py_envs/Mock-v0", &unique_key("vecdemos-train"), &[]);
    let out = dir.join("run");
    let done = std::process::Command::new(env!("CARGO_BIN_EXE_agent"))
        .args(["train", "--env", &server.key, "--connect", &server.endpoint, "--obs-key", "vec"])
        .args(["--demos", &dir_arg, "--demo-successes", "5", "--episodes", "1", "--iterations", "0"])
        .args(["--eval-episodes", "0", "--checkpoint-every", "1"])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert!(done.status.success(), "{stderr}");
    assert!(stderr.contains("only 2 successful demonstrations"), "{stderr}");
    let replay = agent::replay::Replay::load(&out.join("checkpoint/replay.safetensors"), 3, 2).unwrap();
    // The two successes, whole and in order, then the run's own episode.
    let mut k = 0;
    for seed in [5u64, 7] {
        let mut m = MockModel::reset(seed, 2, 4, 4);
        for t in 0..10 {
            let got = replay.get(k);
            let z = m.vec();
            let a = policy(seed, &m.x);
            let (r, _, _) = m.step(&a);
            assert_eq!((got.z, got.a.clone(), got.z_next), (z, a, m.vec()), "seed {seed} step {t}");
            assert!((got.r as f64 - r).abs() < 1e-6 && !got.terminated && got.truncated == (t == 9));
            k += 1;
        }
    }
    assert!(replay.len() > 20 && replay.len() <= 30, "{} transitions", replay.len());

    // --obs-norm standardises with every demonstrated state, the failed episode's too: the
    // checkpointed μ and σ are those of the 3 × 11 observations, computed here from the model.
    let train = |extra: &[&str], out: &std::path::Path| {
        std::process::Command::new(env!("CARGO_BIN_EXE_agent"))
            .args(["train", "--env", &server.key, "--connect", &server.endpoint, "--obs-key", "vec"])
            .args(["--episodes", "1", "--iterations", "5", "--batch", "4", "--eval-episodes", "0"])
            .args(extra)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap()
    };
    let normed = dir.join("normed");
    let done =
        train(&["--demos", &dir_arg, "--obs-norm", "true", "--bc-weight", "1", "--twin-critic", "true"], &normed);
    assert!(done.status.success(), "{}", String::from_utf8_lossy(&done.stderr));
    let mut states: Vec<Vec<f32>> = Vec::new();
    for seed in 5..8u64 {
        let mut m = MockModel::reset(seed, 2, 4, 4);
        states.push(m.vec());
        for _ in 0..10 {
            let a = policy(seed, &m.x);
            m.step(&a);
            states.push(m.vec());
        }
    }
    let n = states.len() as f64;
    let nets =
        candle_core::safetensors::load(normed.join("checkpoint/nets.safetensors"), &candle_core::Device::Cpu).unwrap();
    let stat = |k: &str| nets[k].flatten_all().unwrap().to_vec1::<f32>().unwrap();
    for (j, (mu, sd)) in stat("state_norm.mean").iter().zip(stat("state_norm.std")).enumerate() {
        let mean = states.iter().map(|z| z[j] as f64).sum::<f64>() / n;
        let var = states.iter().map(|z| (z[j] as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!((*mu as f64 - mean).abs() < 1e-5, "entry {j}: μ {mu} vs {mean}");
        assert!((sd as f64 - var.sqrt().max(1e-3)).abs() < 1e-5, "entry {j}: σ {sd} vs {}", var.sqrt());
    }
    assert!(nets.contains_key("critic2.critic.0.weight"), "the second critic is checkpointed");
    // `agent eval` builds the run without its demonstrations: the statistics come from the
    // checkpoint.
    let eval = std::process::Command::new(env!("CARGO_BIN_EXE_agent"))
        .args(["eval", "--env", &server.key, "--connect", &server.endpoint, "--episodes", "1", "--run"])
        .arg(&normed)
        .output()
        .unwrap();
    assert!(eval.status.success(), "{}", String::from_utf8_lossy(&eval.stderr));
    assert!(String::from_utf8_lossy(&eval.stdout).contains("episode 0: return"), "{eval:?}");
    let refused = train(&["--obs-norm", "true"], &dir.join("refused"));
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("pass --demos DIR"), "{refused:?}");
    std::fs::remove_dir_all(dir).unwrap();
}
