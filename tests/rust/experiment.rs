//! `agent experiment` end to end: it starts its own env servers, runs methods × seeds two at a
//! time, resumes by skipping finished runs, and reports (PNG + Table I).

mod common;

use std::process::Command;

use common::*;

fn experiment(file: &std::path::Path, resume: bool) -> std::process::Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_agent"));
    cmd.arg("experiment").arg(file).current_dir(repo());
    if resume {
        cmd.arg("--resume");
    }
    cmd.output().unwrap()
}

#[test]
fn an_experiment_runs_every_method_and_seed_on_its_own_servers_and_reports() {
    let tmp = std::env::temp_dir().join(format!("rlenv-exp-{}", agent::env::random_hex(6)));
    std::fs::create_dir_all(&tmp).unwrap();
    let out = tmp.join("out");
    let (k0, k1) = (unique_key("exp0"), unique_key("exp1"));
    let config = format!(
        r#"
out = "{out}"
seeds = [0, 1]
envs = ["{k0}", "{k1}"]
[server]
command = ["{python}", "-m", "envserver", "serve", "py_envs/Mock-v0"]
ports = [{p0}, {p1}]
[train]
episodes = 3
iterations = 10
batch = 8
obs-key = "vec"
[methods.ou]
explore = "ou"
[methods.trajopt-h2]
explore = "trajopt"
horizon = 2
"#,
        out = out.display(),
        python = python().display(),
        p0 = free_port(),
        p1 = free_port(),
    );
    let file = tmp.join("exp.toml");
    std::fs::write(&file, config).unwrap();
    let first = experiment(&file, false);
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let stdout = String::from_utf8_lossy(&first.stdout);
    for method in ["ou", "trajopt-h2"] {
        for seed in [0, 1] {
            let dir = out.join(method).join(format!("seed{seed}"));
            let rows: Vec<agent::train::EpisodeMetrics> =
                csv::Reader::from_path(dir.join("metrics.csv")).unwrap().deserialize().map(Result::unwrap).collect();
            assert_eq!(rows.iter().map(|r| r.episode).collect::<Vec<_>>(), vec![0, 1, 2], "{method} seed {seed}");
            let run: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(dir.join("run.json")).unwrap()).unwrap();
            assert_eq!(run["seed"], seed, "the run got its seed");
            assert_eq!(run["explore"], if method == "ou" { "ou" } else { "trajopt" });
            assert_eq!(run["iterations"], 10, "shared [train] flags reach every run");
            assert!(stdout.contains(&format!("{method} seed {seed}: done")), "{stdout}");
            // Without a terminal the bars are hidden; each run still reports as it finishes.
            let stderr = String::from_utf8_lossy(&first.stderr);
            assert_eq!(stderr.matches(&format!("{method} seed {seed}: done (")).count(), 1, "{stderr}");
        }
    }
    // Different seeds give different runs.
    let returns = |seed: u64| std::fs::read_to_string(out.join("ou").join(format!("seed{seed}/metrics.csv"))).unwrap();
    assert_ne!(returns(0), returns(1));
    let png = std::fs::read(out.join("curves.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let table = std::fs::read_to_string(out.join("success.md")).unwrap();
    assert!(table.contains("| ou ") && table.contains("| trajopt-h2 "), "{table}");
    let sessions = std::fs::read_to_string(out.join("sessions.jsonl")).unwrap();
    let events: Vec<serde_json::Value> = sessions.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(events.iter().map(|e| e["event"].as_str().unwrap()).collect::<Vec<_>>(), ["start", "end"]);
    assert_eq!(events[1]["runs"].as_array().unwrap().len(), 4);

    let again = experiment(&file, false);
    assert!(!again.status.success(), "a second start without --resume is refused");
    let resumed = experiment(&file, true);
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    assert_eq!(String::from_utf8_lossy(&resumed.stdout).matches(": skipped").count(), 4);

    // A fresh clone holds the CSVs but no checkpoints: finished runs are still finished, and a
    // cut-off one starts over with its partial CSV kept beside it, never overwritten.
    for method in ["ou", "trajopt-h2"] {
        for seed in [0, 1] {
            std::fs::remove_dir_all(out.join(method).join(format!("seed{seed}/checkpoint"))).unwrap();
        }
    }
    let cut = out.join("ou/seed1");
    let whole = std::fs::read_to_string(cut.join("metrics.csv")).unwrap();
    let partial: String = whole.lines().take(3).map(|l| format!("{l}\n")).collect();
    std::fs::write(cut.join("metrics.csv"), &partial).unwrap();
    let again = experiment(&file, true);
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
    let stdout = String::from_utf8_lossy(&again.stdout);
    assert_eq!(stdout.matches(": skipped").count(), 3, "{stdout}");
    assert!(stdout.contains("ou seed 1: done"), "{stdout}");
    let kept: Vec<_> = std::fs::read_dir(&cut)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.starts_with("metrics.csv.abandoned-"))
        .collect();
    assert_eq!(kept.len(), 1, "{kept:?}");
    assert_eq!(std::fs::read_to_string(cut.join(&kept[0])).unwrap(), partial);
    // The same seed from scratch: the same run as before, episode for episode.
    let returns_of = |text: &str| -> Vec<(u64, f64)> {
        csv::Reader::from_reader(text.as_bytes())
            .deserialize::<agent::train::EpisodeMetrics>()
            .map(|r| r.map(|r| (r.episode, r.explore_return)).unwrap())
            .collect()
    };
    let rerun = std::fs::read_to_string(cut.join("metrics.csv")).unwrap();
    assert_eq!(returns_of(&rerun), returns_of(&whole));
    std::fs::remove_dir_all(tmp).unwrap();
}

/// Processes whose command line mentions `needle`.
fn processes_with(needle: &str) -> Vec<String> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        if let Ok(cmd) = std::fs::read(entry.path().join("cmdline")) {
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            if cmd.contains(needle) {
                out.push(cmd);
            }
        }
    }
    out
}

#[test]
fn a_killed_experiment_takes_its_servers_and_runs_with_it_and_resumes_without_gaps() {
    let tmp = std::env::temp_dir().join(format!("rlenv-exp-kill-{}", agent::env::random_hex(6)));
    std::fs::create_dir_all(&tmp).unwrap();
    let out = tmp.join("out");
    let key = unique_key("expkill");
    let config = format!(
        "out = \"{}\"\nseeds = [4]\nenvs = [\"{key}\"]\n[server]\ncommand = [\"{}\", \"-m\", \"envserver\", \"serve\", \"py_envs/Mock-v0\"]\nports = [{}]\n[train]\nepisodes = 40\niterations = 40\nbatch = 8\nobs-key = \"vec\"\ncheckpoint-every = 3\n[methods.ou]\nexplore = \"ou\"\n",
        out.display(),
        python().display(),
        free_port()
    );
    let file = tmp.join("exp.toml");
    std::fs::write(&file, config).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_agent"))
        .arg("experiment")
        .arg(&file)
        .current_dir(repo())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let csv = out.join("ou/seed4/metrics.csv");
    let start = std::time::Instant::now();
    while std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count()) < 8 {
        assert!(start.elapsed().as_secs() < 60, "the experiment made no progress");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    assert_eq!(processes_with(&key).len(), 2, "a server and a run: {:?}", processes_with(&key));
    child.kill().unwrap(); // SIGKILL: no destructor runs
    child.wait().unwrap();
    let killed = std::time::Instant::now();
    while !processes_with(&key).is_empty() {
        assert!(killed.elapsed().as_secs_f64() < 2.0, "left behind: {:?}", processes_with(&key));
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let resumed = experiment(&file, true);
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    let rows: Vec<agent::train::EpisodeMetrics> =
        csv::Reader::from_path(&csv).unwrap().deserialize().map(Result::unwrap).collect();
    assert_eq!(rows.iter().map(|r| r.episode).collect::<Vec<_>>(), (0..40).collect::<Vec<_>>());
    std::fs::remove_dir_all(tmp).unwrap();
}
