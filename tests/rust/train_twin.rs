//! The whole pipeline on the Baxter twin from pixels: demonstrations collected through the
//! server, `agent pretrain`, `agent train` with constrained trajopt and the V critic from the
//! frozen embedding with demonstrations in the replay buffer and the actor's feasibility
//! penalty, then `agent eval` and `agent plot`.

mod common;

use std::path::Path;
use std::process::Command;

use common::*;

fn agent(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_agent")).args(args).current_dir(repo()).output().unwrap();
    assert!(out.status.success(), "agent {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn demonstrations_pretraining_and_constrained_trajopt_training_run_end_to_end_on_the_twin() {
    let tmp = std::env::temp_dir().join(format!("rlenv-twin-train-{}", agent::env::random_hex(6)));
    let (demos, pre, run) = (tmp.join("demos"), tmp.join("pretrained"), tmp.join("run"));
    let collect = Command::new(python())
        .args(["-m", "py_envs.baxter.collect", "--out", s(&demos), "--episodes", "8", "--seed", "0"])
        .current_dir(repo())
        .env("MUJOCO_GL", "egl")
        .output()
        .unwrap();
    assert!(collect.status.success(), "{}", String::from_utf8_lossy(&collect.stderr));
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(demos.join("summary.json")).unwrap()).unwrap();
    let successes = summary["successes"].as_u64().unwrap();
    assert!(successes >= 1, "the demonstrator succeeds sometimes");

    let text = agent(&["pretrain", "--demos", s(&demos), "--out", s(&pre), "--tcn-updates", "40", "--tcn-batch", "8"]);
    assert!(text.contains("8 demonstrations"), "{text}");
    let p = agent::pretrain::Pretrained::load(&pre).unwrap();
    assert_eq!((p.tcn.config().image, p.tcn.config().latent, p.cfg.stack), ([64, 64], 20, 1));
    assert_eq!(p.action_low.len(), 6, "the bounds came from the recordings");

    let server = Server::start("py_envs/BaxterInsertionTwin-v0", &unique_key("twin-train"), &[]);
    let conn = ["--env", server.key.as_str(), "--connect", server.endpoint.as_str()];
    let mut args = vec!["train", "--explore", "trajopt", "--constrained", "true", "--critic", "v", "--horizon", "3"];
    args.extend(["--embedding", s(&pre), "--demos", s(&demos), "--episodes", "4", "--iterations", "20"]);
    args.extend(["--batch", "16", "--checkpoint-every", "2", "--actor-feasibility", "1", "--out", s(&run)]);
    args.extend(conn);
    agent(&args);
    let rows: Vec<agent::train::EpisodeMetrics> =
        csv::Reader::from_path(run.join("metrics.csv")).unwrap().deserialize().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 4);
    let mut steps = 0;
    for (k, r) in rows.iter().enumerate() {
        assert_eq!(r.episode, k as u64);
        assert!(r.env_steps > steps && r.env_steps - steps <= 20, "the twin's episodes last at most 20 steps");
        steps = r.env_steps;
        // Rewards: −1 once at a workspace exit, else the dense insertion reward in [0, 1].
        assert!((-1.0..=20.0).contains(&r.explore_return) && (-1.0..=20.0).contains(&r.eval_return), "{r:?}");
        assert!(["success", "time_limit", "workspace"].contains(&r.termination.as_str()), "{r:?}");
        assert_eq!(r.violation.is_empty(), r.termination != "workspace", "the env says why at a workspace exit");
        assert!(r.psi_error.is_finite() && r.psi_error > 0.0 && r.psi_loss > 0.0, "{r:?}");
        assert!(r.time_env > 0.0 && r.time_embed > 0.0 && r.time_plan > 0.0 && r.time_learn > 0.0, "{r:?}");
        assert!(r.wall_time >= r.time_env + r.time_embed + r.time_plan + r.time_learn, "{r:?}");
    }
    assert_eq!(rows[3].workspace_exits, 0, "the constrained planner keeps every executed action in the boxes");
    // The demonstrations' transitions are in the buffer before the agent's own.
    let replay = agent::replay::Replay::load(&run.join("checkpoint/replay.safetensors"), 20, 6).unwrap();
    assert!(replay.pushed() > steps, "{} pushed, {steps} collected", replay.pushed());
    // With the penalty the buffer keeps each transition's joints: none for the demonstrations,
    // and for the agent's own the joints it started at, so that within an episode the next
    // transition starts where the action led (the servos settle within 0.5°).
    assert_eq!(replay.joints(), 6);
    let slots: Vec<usize> = (0..replay.len()).collect();
    let q = replay.joints_at(&slots);
    let demo = q.iter().take_while(|q| q.is_none()).count();
    assert_eq!(replay.len() - demo, steps as usize, "the agent's transitions all have joints");
    let (low, high) = (&p.action_low, &p.action_high);
    for i in demo..replay.len() - 1 {
        let t = replay.get(i);
        if t.terminated || t.truncated {
            continue;
        }
        let (q0, q1) = (q[i].as_ref().unwrap(), q[i + 1].as_ref().unwrap());
        for j in 0..6 {
            let delta = (low[j] + high[j]) / 2.0 + (high[j] - low[j]) / 2.0 * t.a[j] as f64;
            assert!((q0[j] + delta - q1[j]).abs() < 0.02, "slot {i} joint {j}: {} + {delta} vs {}", q0[j], q1[j]);
        }
    }

    let eval = agent(&[&["eval", "--run", s(&run), "--episodes", "2"][..], &conn[..]].concat());
    assert!(eval.contains("after 4 training episodes") && eval.contains("success"), "{eval}");
    let plot = agent(&["plot", s(&run)]);
    assert!(plot.contains("Success"), "{plot}");
    let png = std::fs::read(run.join("curves.png")).unwrap();
    assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), 1600);
    std::fs::remove_dir_all(tmp).unwrap();
}
