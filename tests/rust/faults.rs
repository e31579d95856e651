//! Server faults under training: an env server killed with SIGKILL in the middle of an
//! exploration episode, `agent train --reconnect`, a restarted server, and steps that outlast the
//! env's step timeout.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use agent::env::ZenohEnv;
use agent::replay::Replay;
use common::*;

const MOCK: &str = "py_envs/Mock-v0";
const EPISODES: usize = 5;

fn wait_for<T>(limit: Duration, what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(start.elapsed() < limit, "{what} did not happen within {limit:?}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn rows(path: &std::path::Path) -> Vec<agent::train::EpisodeMetrics> {
    csv::Reader::from_path(path).map_or(Vec::new(), |mut r| r.deserialize().map_while(Result::ok).collect())
}

/// Every held transition obeys the mock's closed form, and consecutive ones chain within an
/// episode; returns the episodes' lengths and how each ended (terminated, truncated).
fn check_buffer(replay: &Replay) -> Vec<(usize, bool, bool)> {
    let mut episodes = Vec::new();
    let mut len = 0;
    for i in 0..replay.len() {
        let tr = replay.get(i);
        if len == 0 {
            assert_eq!(tr.z[2], 0.0, "transition {i} starts an episode at t = 0");
        } else {
            assert_eq!(tr.z, replay.get(i - 1).z_next, "transition {i} follows the one before");
        }
        for k in 0..2 {
            let x = 0.5 * tr.z[k] as f64 + tr.a[k] as f64;
            assert!((tr.z_next[k] as f64 - x).abs() < 1e-6, "transition {i}: x' = 0.5 x + a");
        }
        assert_eq!(tr.z_next[2], tr.z[2] + 1.0, "transition {i}: t advances by one");
        let r: f64 = tr.z_next[..2].iter().map(|&x| (x as f64).powi(2)).sum();
        assert!((tr.r as f64 + r).abs() < 1e-5, "transition {i}: r = -|x'|²");
        len += 1;
        if replay.ends_episode(i) {
            episodes.push((len, tr.terminated, tr.truncated));
            len = 0;
        }
    }
    assert_eq!(len, 0, "the buffer ends with a whole episode");
    episodes
}

#[test]
fn training_survives_a_server_killed_mid_episode_and_loses_no_transition() {
    let key = unique_key("reconnect");
    let slow = ["--env-kwargs", r#"{"step_delay_s": 0.03}"#];
    let mut server = Server::start(MOCK, &key, &slow);
    let endpoint = server.endpoint.clone();
    let out = std::env::temp_dir().join(format!("rlenv-reconnect-{}", agent::env::random_hex(6)));
    let watch = ZenohEnv::connect(&key, server.client()).unwrap();
    let mut agent = Command::new(env!("CARGO_BIN_EXE_agent"))
        .args(["train", "--env", &key, "--connect", &endpoint, "--explore", "ou", "--obs-key", "vec"])
        .args(["--episodes", &EPISODES.to_string(), "--iterations", "20", "--batch", "8", "--seed", "5"])
        .args(["--reconnect", "30", "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, said) = mpsc::channel();
    let stderr = agent.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send((Instant::now(), line));
        }
    });

    // Episode ids count up from a random base at each reset, and the agent alternates exploration
    // and evaluation episodes: exploration episode 2 is base + 4. The mock cannot end an episode
    // before its 4th step (|x| ≤ 1.875 after 3), so a kill once t ≥ 3 is seen lands inside it.
    let csv = out.join("metrics.csv");
    let base = wait_for(Duration::from_secs(60), "the first episode", || watch.status().ok()?.episode);
    wait_for(Duration::from_secs(60), "exploration episode 2 at t ≥ 3", || {
        let s = watch.status().ok()?;
        (s.episode == Some(base + 4) && s.t.is_some_and(|t| t >= 3)).then_some(())
    });
    let killed = Instant::now();
    server.kill();
    drop(watch);
    let (noticed, line) =
        wait_for(Duration::from_secs(5), "the agent's notice", || said.try_iter().find(|(_, l)| l.contains("lost")));
    eprintln!("faults: the agent noticed the kill after {:?}", noticed - killed);
    assert!(noticed - killed < Duration::from_secs(2), "noticed {:?} after the kill: {line}", noticed - killed);
    assert!(line.contains(&key) && line.contains("--reconnect"), "{line}");

    std::thread::sleep(Duration::from_millis(500));
    let _server = Server::start_at(MOCK, &key, &endpoint, &slow);
    let status = wait_for(Duration::from_secs(120), "the run's end", || agent.try_wait().unwrap());
    assert!(status.success(), "the run went on after the restart");
    let back: Vec<String> = said.try_iter().map(|(_, l)| l).filter(|l| l.contains("back after")).collect();
    assert_eq!(back.len(), 1, "{back:?}");
    assert!(back[0].contains("restarted"), "{}", back[0]);

    let rows = rows(&csv);
    assert_eq!(rows.iter().map(|r| r.episode).collect::<Vec<_>>(), (0..EPISODES as u64).collect::<Vec<_>>());
    let cut: Vec<u64> = rows.iter().filter(|r| r.termination == agent::train::INTERRUPTED).map(|r| r.episode).collect();
    assert_eq!(cut, [2], "exactly the episode the kill landed in is marked: {rows:?}");

    let replay = Replay::load(&out.join("checkpoint/replay.safetensors"), 3, 2).unwrap();
    assert_eq!(replay.pushed(), rows.last().unwrap().env_steps, "every step counted is held, once");
    let episodes = check_buffer(&replay);
    let lengths: Vec<u64> = episodes.iter().map(|e| e.0 as u64).collect();
    let counted: Vec<u64> = rows
        .iter()
        .scan(0, |before, r| Some(std::mem::replace(before, r.env_steps)).map(|b| r.env_steps - b))
        .collect();
    assert_eq!(lengths, counted, "each episode's transitions, as many as its row counts");
    let (len, terminated, truncated) = episodes[2];
    assert!((3..10).contains(&len), "the interrupted episode holds the {len} steps answered before the kill");
    assert!(truncated && !terminated, "an interrupted episode bootstraps: truncated, not terminated");
    std::fs::remove_dir_all(out).unwrap();
}

#[test]
fn without_reconnect_a_killed_server_stops_the_run_with_a_hint() {
    let key = unique_key("noreconnect");
    let mut server = Server::start(MOCK, &key, &["--env-kwargs", r#"{"step_delay_s": 0.03}"#]);
    let out = std::env::temp_dir().join(format!("rlenv-noreconnect-{}", agent::env::random_hex(6)));
    let agent = Command::new(env!("CARGO_BIN_EXE_agent"))
        .args(["train", "--env", &key, "--connect", &server.endpoint, "--obs-key", "vec", "--episodes", "50"])
        .args(["--iterations", "5", "--batch", "8", "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for(Duration::from_secs(60), "one episode", || (!rows(&out.join("metrics.csv")).is_empty()).then_some(()));
    server.kill();
    let output = agent.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(text.contains("is gone") && text.contains("--reconnect"), "{text}");
    std::fs::remove_dir_all(out).unwrap();
}

/// `agent train` against a Mock whose every step outlasts the server's step timeout.
fn train_slow(key: &str, server: &Server, retries: &str, out: &std::path::Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_agent"))
        .args(["train", "--env", key, "--connect", &server.endpoint, "--obs-key", "vec", "--episodes", "1"])
        .args(["--iterations", "2", "--batch", "4", "--eval-episodes", "1", "--step-retries", retries, "--out"])
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn a_step_past_the_timeout_is_asked_for_again_and_a_bounded_count_stops_with_a_hint() {
    let key = unique_key("slowstep");
    // Each step takes 0.15 s against a 0.06 s timeout: answered `timeout` twice, then from the cache.
    let server = Server::start(MOCK, &key, &["--env-kwargs", r#"{"step_delay_s": 0.15}"#, "--step-timeout", "0.06"]);
    let out = std::env::temp_dir().join(format!("rlenv-slowstep-{}", agent::env::random_hex(6)));
    let done = train_slow(&key, &server, "5", &out);
    let text = String::from_utf8_lossy(&done.stderr);
    assert!(done.status.success(), "{text}");
    assert!(text.contains("ran past the env's step timeout (0.06 s); asking for it again (1 of 5)"), "{text}");
    assert!(!text.contains("(3 of 5)"), "a step waits at most 0.15 s, three timeouts: {text}");
    let got = rows(&out.join("metrics.csv"));
    assert_eq!(got.len(), 1);
    // The Mock's episode is at most 10 steps, and each was taken once (t follows the cache's reply).
    assert!((1..=10).contains(&got[0].env_steps), "{got:?}");
    std::fs::remove_dir_all(&out).unwrap();

    let done = train_slow(&key, &server, "0", &out);
    let text = String::from_utf8_lossy(&done.stderr);
    assert!(!done.status.success());
    assert!(
        text.contains("still running after 1 × the env's step timeout (0.06 s each); serve it with a larger"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&out);
}
