//! `agent train` end to end over a served env: the CSV holds one consistent row per episode.

mod common;

use std::process::Command;

use common::*;

fn run_train(server: &Server, explore: &str, out: &std::path::Path) -> Vec<csv::StringRecord> {
    let status = Command::new(env!("CARGO_BIN_EXE_agent"))
        .args(["train", "--env", &server.key, "--connect", &server.endpoint, "--explore", explore])
        .args(["--obs-key", "vec", "--episodes", "3", "--iterations", "20", "--batch", "8", "--horizon", "2"])
        .arg("--out")
        .arg(out)
        .status()
        .unwrap();
    assert!(status.success());
    let mut reader = csv::Reader::from_path(out.join("metrics.csv")).unwrap();
    let header = reader.headers().unwrap().clone();
    assert_eq!(&header[0], "episode");
    assert_eq!(&header[1], "env_steps");
    reader.records().map(Result::unwrap).collect()
}

#[test]
fn agent_train_on_the_mock_writes_one_row_per_episode() {
    let server = Server::start("py_envs/Mock-v0", &unique_key("train"), &[]);
    for explore in ["ou", "trajopt"] {
        let out = std::env::temp_dir().join(format!("rlenv-train-{explore}-{}", agent::env::random_hex(6)));
        let rows = run_train(&server, explore, &out);
        assert_eq!(rows.len(), 3, "{explore}");
        for (k, row) in rows.iter().enumerate() {
            assert_eq!(row[0].parse::<u64>().unwrap(), k as u64);
            // The mock truncates at 10 steps unless pushed out of range earlier.
            let steps: u64 = row[1].parse().unwrap();
            assert!(steps <= 10 * (k as u64 + 1) && steps >= 5 * (k as u64 + 1), "{explore}: steps {steps}");
            let (explore_return, eval_return): (f64, f64) = (row[2].parse().unwrap(), row[3].parse().unwrap());
            // Rewards are −‖x‖², at most 10 steps with ‖x‖ ≤ 2 per coordinate.
            assert!((-80.0..=0.0).contains(&explore_return) && (-80.0..=0.0).contains(&eval_return));
        }
        std::fs::remove_dir_all(out).unwrap();
    }
}

fn rows_of(path: &std::path::Path) -> Vec<agent::train::EpisodeMetrics> {
    csv::Reader::from_path(path).unwrap().deserialize().map(Result::unwrap).collect()
}

fn train_cmd(server: &Server, out: &std::path::Path, extra: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_agent"));
    cmd.args(["train", "--env", &server.key, "--connect", &server.endpoint, "--explore", "ou", "--obs-key", "vec"])
        .args(["--episodes", "8", "--iterations", "60", "--batch", "8", "--checkpoint-every", "2", "--seed", "3"])
        .arg("--out")
        .arg(out)
        .args(extra)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    cmd
}

/// `agent train` on the mock for `episodes` with `flags` on top of [`train_cmd`]'s; its rows.
fn run_on_mock(
    server: &Server,
    out: &std::path::Path,
    episodes: usize,
    flags: &[&str],
) -> Vec<agent::train::EpisodeMetrics> {
    let episodes = episodes.to_string();
    let mut cmd = train_cmd(server, out, &[&["--episodes", &episodes], flags].concat());
    assert!(cmd.status().unwrap().success(), "{}", out.display());
    rows_of(&out.join("metrics.csv"))
}

/// `agent train` with `flags` fails and says `says`.
fn refused(server: &Server, out: &std::path::Path, flags: &[&str], says: &str) {
    let out = train_cmd(server, out, flags).stderr(std::process::Stdio::piped()).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains(says), "{out:?}");
}

fn replay_pushed(out: &std::path::Path) -> (usize, u64) {
    let r = agent::replay::Replay::load(&out.join("checkpoint/replay.safetensors"), 3, 2).unwrap();
    (r.len(), r.pushed())
}

#[test]
fn a_run_killed_with_sigkill_resumes_at_its_checkpoint_and_ends_as_an_uninterrupted_one() {
    killed_and_resumed(&[]);
}

/// The same with TD3's second critic and delayed actor (their networks, optimiser and update
/// counter are checkpointed too; 60 iterations per episode are not a multiple of the delay, so a
/// counter restarted at 0 would change the run) and a clipped target.
#[test]
fn a_killed_td3_run_resumes_as_an_uninterrupted_one() {
    killed_and_resumed(&["--twin-critic", "true", "--policy-delay", "7", "--target-clip", "-30,30"]);
}

/// With the time limit as terminal and n-step returns (settings of the run, not of the stored
/// buffer: the resumed run must set them again).
#[test]
fn a_killed_run_with_terminal_time_limits_and_n_step_returns_resumes_as_an_uninterrupted_one() {
    killed_and_resumed(&["--time-limit-terminal", "true", "--n-step", "3"]);
}

#[test]
fn terminal_time_limits_and_n_step_returns_change_the_critic_and_a_radius_bounds_the_plan() {
    let server = Server::start("py_envs/Mock-v0", &unique_key("ends"), &[]);
    let tmp = std::env::temp_dir().join(format!("rlenv-ends-{}", agent::env::random_hex(6)));
    let run = |name: &str, flags: &[&str]| run_on_mock(&server, &tmp.join(name), 3, flags);
    // The mock's episodes end at its 10-step time limit, so the critic's targets differ from the
    // first training iteration on, and so does the actor trained on it.
    let (bootstrapped, ended) = (run("boot", &[]), run("ended", &["--time-limit-terminal", "true"]));
    assert_eq!(bootstrapped[0].explore_return, ended[0].explore_return, "the same first episode");
    assert_ne!(bootstrapped[0].eval_return, ended[0].eval_return);
    let n_step = run("n-step", &["--n-step", "4"]);
    assert_eq!(bootstrapped[0].explore_return, n_step[0].explore_return);
    assert_ne!(bootstrapped[0].eval_return, n_step[0].eval_return);
    // ‖a − π(z)‖₂ ≤ √2 · 0.1 for two action dimensions within 0.1 of π's each; unbounded, the
    // untrained critic's plan goes much further.
    let planned = |flags: &[&str]| run(&format!("plan{}", flags.len()), &[&["--explore", "trajopt"], flags].concat());
    let free = planned(&[]);
    let near = planned(&["--plan-radius", "0.1"]);
    assert!(near.iter().all(|r| r.mean_plan_deviation <= 0.1 * 2f64.sqrt() + 1e-6), "{near:?}");
    assert!(free.iter().any(|r| r.mean_plan_deviation > 0.2), "{free:?}");
    refused(&server, &tmp.join("ou"), &["--plan-radius", "0.1"], "pass --explore trajopt");
    std::fs::remove_dir_all(tmp).unwrap();
}

/// The critics' layer normalisation changes what the critic learns from the first episode on,
/// and the planner plans through it.
#[test]
fn a_layer_normalised_critic_trains_and_the_planner_plans_through_it() {
    let server = Server::start("py_envs/Mock-v0", &unique_key("layernorm"), &[]);
    let tmp = std::env::temp_dir().join(format!("rlenv-layernorm-{}", agent::env::random_hex(6)));
    let run = |name: &str, flags: &[&str]| run_on_mock(&server, &tmp.join(name), 2, flags);
    let (plain, normed) = (run("plain", &[]), run("normed", &["--critic-layer-norm", "true"]));
    assert_eq!(plain[0].explore_return, normed[0].explore_return, "the same first episode");
    assert_ne!(plain[0].eval_return, normed[0].eval_return);
    let planned = run("planned", &["--critic-layer-norm", "true", "--explore", "trajopt"]);
    assert_eq!(planned.len(), 2);
    assert!(planned.iter().all(|r| r.mean_plan_deviation > 0.0), "{planned:?}");
    std::fs::remove_dir_all(tmp).unwrap();
}

/// Ψ trained on a loss unrolled over 3 steps: the same first episode, another Ψ loss from the
/// first training on (it averages chained predictions), so another Ψ after it; 0 steps refused.
#[test]
fn an_unrolled_psi_loss_trains_another_psi() {
    let server = Server::start("py_envs/Mock-v0", &unique_key("unroll"), &[]);
    let tmp = std::env::temp_dir().join(format!("rlenv-unroll-{}", agent::env::random_hex(6)));
    let (one, three) = (
        run_on_mock(&server, &tmp.join("one"), 2, &[]),
        run_on_mock(&server, &tmp.join("three"), 2, &["--psi-unroll", "3"]),
    );
    assert_eq!(one[0].explore_return, three[0].explore_return, "the same first episode");
    assert_eq!(one[0].psi_error, three[0].psi_error, "the same untrained Ψ");
    assert!(three.iter().all(|r| r.psi_loss.is_finite() && r.psi_loss > 0.0), "{three:?}");
    assert_ne!(one[0].psi_loss, three[0].psi_loss);
    assert_ne!(one[1].psi_error, three[1].psi_error);
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.join("three/run.json")).unwrap()).unwrap();
    assert_eq!(run.get("psi_unroll").and_then(|v| v.as_u64()), Some(3), "{run}");
    refused(&server, &tmp.join("zero"), &["--psi-unroll", "0"], "--psi-unroll");
    std::fs::remove_dir_all(tmp).unwrap();
}

fn killed_and_resumed(flags: &[&str]) {
    // A TTL far longer than the test: only the dead agent's vanished liveliness token can free the
    // env for the resumed one in time.
    let server = Server::start("py_envs/Mock-v0", &unique_key("resume"), &["--lease-ttl", "600"]);
    let watch = agent::env::ZenohEnv::connect(&server.key, server.client()).unwrap();
    let tmp = std::env::temp_dir().join(format!("rlenv-resume-{}", agent::env::random_hex(6)));
    let (whole, cut) = (tmp.join("whole"), tmp.join("cut"));
    assert!(train_cmd(&server, &whole, flags).status().unwrap().success());
    let reference = rows_of(&whole.join("metrics.csv"));
    assert_eq!(reference.iter().map(|r| r.episode).collect::<Vec<_>>(), (0..8).collect::<Vec<_>>());

    let mut child = train_cmd(&server, &cut, flags).spawn().unwrap();
    let start = std::time::Instant::now();
    while std::fs::read_to_string(cut.join("metrics.csv")).map_or(0, |t| t.lines().count()) < 6 {
        assert!(start.elapsed().as_secs() < 60, "the run made no progress");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    assert!(watch.status().unwrap().holder.is_some(), "the run holds the env");
    let killed = std::time::Instant::now();
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    while watch.status().unwrap().holder.is_some() {
        assert!(killed.elapsed().as_secs() < 3, "the dead agent's lease outlived its liveliness token");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    eprintln!("train: the dead agent's lease was dropped {:?} after the kill", killed.elapsed());
    let at_kill = rows_of(&cut.join("metrics.csv")).len();
    assert!((5..8).contains(&at_kill), "killed after {at_kill} episodes");
    // The CSV without its checkpoint (a fresh clone): --resume refuses rather than start over.
    let orphan = tmp.join("orphan");
    std::fs::create_dir_all(&orphan).unwrap();
    std::fs::copy(cut.join("metrics.csv"), orphan.join("metrics.csv")).unwrap();
    let csv_before = std::fs::read(orphan.join("metrics.csv")).unwrap();
    let orphaned = train_cmd(&server, &orphan, &[flags, &["--resume"]].concat())
        .stderr(std::process::Stdio::piped())
        .output()
        .unwrap();
    assert!(!orphaned.status.success());
    assert!(String::from_utf8_lossy(&orphaned.stderr).contains("no checkpoint"), "{orphaned:?}");
    assert_eq!(std::fs::read(orphan.join("metrics.csv")).unwrap(), csv_before, "the CSV is untouched");
    let refused = train_cmd(&server, &cut, flags).status().unwrap();
    assert!(!refused.success(), "a second run into the same --out without --resume is refused");
    let resumed = train_cmd(&server, &cut, &[flags, &["--resume"]].concat()).output().unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    let rows = rows_of(&cut.join("metrics.csv"));
    assert_eq!(rows.iter().map(|r| r.episode).collect::<Vec<_>>(), (0..8).collect::<Vec<_>>(), "no gap, no duplicate");
    // Same seeds, same restored RNGs, optimisers and replay: the same run, row for row.
    for (a, b) in reference.iter().zip(&rows) {
        assert_eq!((a.env_steps, a.termination.as_str()), (b.env_steps, b.termination.as_str()));
        assert!((a.explore_return - b.explore_return).abs() < 1e-9, "episode {}: {a:?} vs {b:?}", a.episode);
        assert!((a.eval_return - b.eval_return).abs() < 1e-9, "episode {}", a.episode);
        assert!((a.psi_loss - b.psi_loss).abs() < 1e-9, "episode {}", a.episode);
    }
    assert_eq!(replay_pushed(&cut), replay_pushed(&whole), "the buffer holds every transition once");
    assert_eq!(replay_pushed(&cut).1, reference.last().unwrap().env_steps);
    std::fs::remove_dir_all(tmp).unwrap();
}

/// "No change" error of the replay's episodes at k = 1..=k, computed here from the buffer file.
fn still_errors(replay: &agent::replay::Replay, k: usize) -> Vec<f64> {
    let mut episodes: Vec<Vec<Vec<f32>>> = vec![Vec::new()];
    for i in 0..replay.len() {
        let t = replay.get(i);
        episodes.last_mut().unwrap().push(t.z.clone());
        if t.terminated || t.truncated {
            episodes.last_mut().unwrap().push(t.z_next.clone());
            episodes.push(Vec::new());
        }
    }
    (1..=k)
        .map(|j| {
            let d: Vec<f64> = episodes
                .iter()
                .flat_map(|e| (j..e.len()).map(move |t| (t, e)))
                .map(|(t, e)| e[t].iter().zip(&e[t - j]).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>().sqrt())
                .collect();
            d.iter().sum::<f64>() / d.len() as f64
        })
        .collect()
}

#[test]
fn agent_diagnose_reads_the_runs_buffer_and_traces_the_policy() {
    let server = Server::start("py_envs/Mock-v0", &unique_key("diagnose"), &[]);
    let out = std::env::temp_dir().join(format!("rlenv-diagnose-{}", agent::env::random_hex(6)));
    let train = train_cmd(&server, &out, &["--critic", "v", "--anchor-v", "true", "--episodes", "4"]).status();
    assert!(train.unwrap().success());
    let output = Command::new(env!("CARGO_BIN_EXE_agent"))
        .args(["diagnose", "--env", &server.key, "--connect", &server.endpoint, "--k", "3", "--trace", "1"])
        .arg("--run")
        .arg(&out)
        .output()
        .unwrap();
    let text = String::from_utf8(output.stdout).unwrap();
    assert!(output.status.success(), "{text}{}", String::from_utf8_lossy(&output.stderr));
    let replay = agent::replay::Replay::load(&out.join("checkpoint/replay.safetensors"), 3, 2).unwrap();
    assert!(text.contains(&format!("after 4 episodes: 4 episodes, {} transitions", replay.len())), "{text}");
    let still = still_errors(&replay, 3);
    let rows: Vec<Vec<f64>> = text
        .lines()
        .filter(|l| l.split_whitespace().count() == 4 && l.trim_start().starts_with(['1', '2', '3']))
        .map(|l| l.split_whitespace().map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 3, "{text}");
    for (k, row) in rows.iter().enumerate() {
        assert_eq!(row[0], (k + 1) as f64);
        assert!(
            (row[2] - still[k]).abs() < 1e-3,
            "k = {}: no change {} vs {} from the buffer",
            k + 1,
            row[2],
            still[k]
        );
        assert!(row[1] > 0.0 && (row[3] - row[1] / row[2]).abs() < 0.01, "{row:?}");
    }
    assert!(text.contains("critic: V(Ψ(z, a)) − V(z′)"), "{text}");
    let trace: Vec<&str> = text.lines().skip_while(|l| !l.starts_with("trace 0")).skip(1).collect();
    assert!((1..=10).contains(&trace.len()) && trace.last().unwrap().contains("end: "), "{text}");
    assert!(trace.iter().all(|l| l.contains("π [") && l.matches(['+', '-']).count() >= 4), "{text}");
    std::fs::remove_dir_all(out).unwrap();
}

/// The mock's return from a reset with `seed` under `policy` (10 steps unless it terminates), by
/// its closed form.
fn mock_return(seed: u64, policy: impl Fn(&[f64]) -> Vec<f32>) -> f64 {
    let mut m = MockModel::reset(seed, 2, 4, 4);
    let mut total = 0.0;
    for _ in 0..10 {
        let a = policy(&m.x);
        let (r, terminated, _) = m.step(&a);
        total += r;
        if terminated {
            break;
        }
    }
    total
}

#[test]
fn ddpg_from_the_state_learns_the_mocks_closed_form_policy() {
    // x′ = 0.5 x + a, r = −‖x′‖²: a = −x/2 is optimal (return 0); doing nothing costs ‖x₀‖²/3.
    // The actor starts near a = 0 (output layer in ±3e-3), so it must learn to beat that. Trained
    // after every step, as SB3's DDPG, with a warm-up; small networks keep it to seconds.
    let server = Server::start("py_envs/Mock-v0", &unique_key("learn"), &[]);
    let out = std::env::temp_dir().join(format!("rlenv-learn-{}", agent::env::random_hex(6)));
    let status = Command::new(env!("CARGO_BIN_EXE_agent"))
        .args(["train", "--env", &server.key, "--connect", &server.endpoint, "--obs-key", "vec"])
        .args(["--explore", "gaussian", "--sigma", "0.3", "--episodes", "60", "--eval-episodes", "3"])
        .args(["--updates-per-step", "4", "--warmup-steps", "50", "--batch", "32", "--gamma", "0.5"])
        .args(["--tau", "0.01", "--actor-lr", "1e-3", "--actor-hidden", "64,64", "--critic-hidden", "64,64"])
        .args(["--psi-hidden", "32", "--threads", "1"])
        .arg("--out")
        .arg(&out)
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let rows = rows_of(&out.join("metrics.csv"));
    assert_eq!(rows.len(), 60);
    // Warm-up: no update (Ψ's loss is 0) until 50 env steps have been taken.
    for r in &rows {
        match r.env_steps {
            s if s < 50 => assert_eq!(r.psi_loss, 0.0, "episode {} trained during the warm-up", r.episode),
            s if s >= 60 => assert!(r.psi_loss > 0.0, "episode {} did not train", r.episode),
            _ => {}
        }
        assert!(r.psi_error_still > 0.0 && r.psi_error.is_finite(), "{r:?}");
    }
    // The evaluation episodes of the last 5 training episodes against the closed form on the
    // same resets (seed 1_000_000_007 + 97 e + k, the trainer's evaluation seeds).
    let (mut learned, mut idle) = (0.0, 0.0);
    for r in &rows[55..] {
        learned += r.eval_return;
        idle += (0..3u64).map(|k| mock_return(1_000_000_007 + r.episode * 97 + k, |_| vec![0.0; 2])).sum::<f64>() / 3.0;
    }
    let best: f64 =
        (0..3u64).map(|k| mock_return(1_000_000_007 + k, |x| x.iter().map(|v| (-v / 2.0) as f32).collect())).sum();
    assert!(best > -1e-9, "a = −x/2 reaches x = 0 at once (up to float32 actions): {best}");
    eprintln!(
        "learn: mean evaluation return {:.4} over the last 5 episodes; doing nothing {:.4}",
        learned / 5.0,
        idle / 5.0
    );
    // Seeds 0-3 of these settings end at 0.08-0.25 of doing nothing's cost; an actor that learned
    // nothing stays at 1.
    assert!(learned / 5.0 > 0.4 * idle / 5.0, "learned {} vs doing nothing {}", learned / 5.0, idle / 5.0);
    std::fs::remove_dir_all(out).unwrap();
}
