//! Same seed, same command, same machine: the same bytes. Pretraining (embedding and Ψ) and
//! training from pixels on the Mock write identical safetensors files run after run and
//! whatever the thread count.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use agent::env::{random_hex, ZenohEnv};
use common::*;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Runs `agent args…` with RAYON_NUM_THREADS = `threads` in its environment.
fn agent(args: &[&str], threads: usize) {
    let out = Command::new(env!("CARGO_BIN_EXE_agent"))
        .args(args)
        .env("RAYON_NUM_THREADS", threads.to_string())
        .current_dir(repo())
        .output()
        .unwrap();
    assert!(out.status.success(), "agent {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

fn bytes(p: PathBuf) -> Vec<u8> {
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Four recorded Mock episodes with 32×32 images.
fn record(dir: &Path) {
    let mut server =
        Server::start("py_envs/Mock-v0", &unique_key("det-rec"), &["--record", s(dir), "--env-kwargs", KWARGS]);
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
}

// 32×32: large enough that the first layer's products are split over threads when there are two.
const KWARGS: &str = r#"{"image_shape": [32, 32]}"#;

#[test]
fn pretraining_and_training_write_the_same_bytes_whatever_the_thread_count() {
    let tmp = std::env::temp_dir().join(format!("rlenv-det-{}", random_hex(6)));
    let demos = tmp.join("demos");
    record(&demos);
    let pre = |out: &Path, threads| {
        let args = ["pretrain", "--demos", s(&demos), "--out", s(out), "--tcn-updates", "30", "--tcn-batch", "4"];
        agent(&[&args[..], &["--psi-updates", "40", "--psi-batch", "8"]].concat(), threads);
    };
    let (pre_a, pre_b, pre_c) = (tmp.join("pre-a"), tmp.join("pre-b"), tmp.join("pre-c"));
    pre(&pre_a, 1);
    pre(&pre_b, 1);
    pre(&pre_c, 2);
    let nets = bytes(pre_a.join("nets.safetensors"));
    assert_eq!(nets, bytes(pre_b.join("nets.safetensors")), "pretraining twice");
    assert_eq!(nets, bytes(pre_c.join("nets.safetensors")), "pretraining with RAYON_NUM_THREADS=2");

    let server = Server::start("py_envs/Mock-v0", &unique_key("det-train"), &["--env-kwargs", KWARGS]);
    let train = |out: &Path, threads: usize| {
        let t = threads.to_string();
        let mut args = vec!["train", "--env", &server.key, "--connect", &server.endpoint, "--embedding", s(&pre_a)];
        args.extend(["--explore", "trajopt", "--critic", "v", "--horizon", "2", "--episodes", "3"]);
        args.extend(["--iterations", "15", "--batch", "16", "--checkpoint-every", "3", "--seed", "5"]);
        args.extend(["--threads", &t, "--out", s(out)]);
        agent(&args, threads);
    };
    let (run_a, run_b) = (tmp.join("run-a"), tmp.join("run-b"));
    train(&run_a, 1);
    train(&run_b, 2);
    for file in ["nets.safetensors", "optim.safetensors", "replay.safetensors"] {
        let (a, b) = (bytes(run_a.join("checkpoint").join(file)), bytes(run_b.join("checkpoint").join(file)));
        assert!(a == b, "training with 1 and 2 threads: {file} differs");
    }
    std::fs::remove_dir_all(tmp).unwrap();
}
