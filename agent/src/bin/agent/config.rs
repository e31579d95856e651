//! `--config FILE.toml`: any flag of a subcommand can come from a TOML file. Its top-level keys
//! are the subcommand's long flag names (`horizon = 3`, `explore = "trajopt"`, `connect =
//! ["tcp/…"]`); flags given on the command line win over the file.

use std::path::Path;

use clap::CommandFactory;

/// Why a config file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Unreadable or not TOML.
    #[error("config file {path}: {message}")]
    File {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
    /// A key that is no flag of the subcommand.
    #[error("config file {path}: `{key}` is not a flag of `agent {command}`; `agent {command} --help` lists them")]
    Unknown {
        /// The file.
        path: String,
        /// The key.
        key: String,
        /// The subcommand.
        command: String,
    },
}

/// `argv` with the flags of any `--config FILE` spliced in right after the subcommand's name,
/// so that later (command-line) occurrences override them.
pub fn expand(argv: Vec<String>) -> Result<Vec<String>, ConfigError> {
    let Some(at) = argv.iter().position(|a| a == "--config" || a.starts_with("--config=")) else { return Ok(argv) };
    let (path, skip) = match argv[at].strip_prefix("--config=") {
        Some(p) => (p.to_owned(), 1),
        None => match argv.get(at + 1) {
            Some(p) => (p.clone(), 2),
            None => return Ok(argv), // clap reports the missing value
        },
    };
    let mut rest: Vec<String> = argv[..at].to_vec();
    rest.extend(argv[at + skip..].iter().cloned());
    // The subcommand path: leading words naming nested subcommands.
    let mut cmd = crate::Cli::command();
    let mut depth = 1;
    let mut names = Vec::new();
    while let Some(word) = rest.get(depth) {
        match cmd.find_subcommand(word) {
            Some(sub) => {
                names.push(word.clone());
                cmd = sub.clone();
                depth += 1;
            }
            None => break,
        }
    }
    let flags = flags_of(&cmd, Path::new(&path), &names.join(" "))?;
    let mut out: Vec<String> = rest[..depth].to_vec();
    out.extend(flags);
    out.extend(rest[depth..].iter().cloned());
    Ok(out)
}

fn flags_of(cmd: &clap::Command, path: &Path, command: &str) -> Result<Vec<String>, ConfigError> {
    let p = path.display().to_string();
    let text =
        std::fs::read_to_string(path).map_err(|e| ConfigError::File { path: p.clone(), message: e.to_string() })?;
    let table: toml::Table = text
        .parse()
        .map_err(|e| ConfigError::File { path: p.clone(), message: agent::train::config::toml_error(&text, &e) })?;
    agent::train::config::toml_flags(cmd, &table, &["config"]).map_err(|e| match e {
        agent::train::RunConfigError::Unknown(key) => {
            ConfigError::Unknown { path: p, key, command: command.to_owned() }
        }
        other => ConfigError::File { path: p, message: other.to_string() },
    })
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;
    use crate::{Cli, Command};

    fn file(text: &str) -> std::path::PathBuf {
        let p = std::env::temp_dir().join(format!("agent-config-{}.toml", agent::env::random_hex(6)));
        std::fs::write(&p, text).unwrap();
        p
    }

    fn train(argv: &[&str]) -> crate::train_cmd::TrainArgs {
        let argv = expand(argv.iter().map(|s| s.to_string()).collect()).unwrap();
        match Cli::try_parse_from(argv).unwrap().command {
            Command::Train(a) => *a,
            _ => panic!("not a train command"),
        }
    }

    #[test]
    fn flags_come_from_the_file_and_the_command_line_wins() {
        let p = file("explore = \"trajopt\"\nhorizon = 5\nconstrained = false\nobs_key = \"vec\"\nconnect = [\"tcp/a:1\", \"tcp/b:2\"]\nresume = true\n");
        let path = p.to_str().unwrap();
        let a = train(&["agent", "train", "--config", path]);
        assert_eq!(a.run.explore, agent::explore::ExploreKind::Trajopt);
        assert_eq!((a.run.horizon, a.run.constrained, a.resume), (5, false, true));
        assert_eq!(a.run.obs_key.as_deref(), Some("vec"));
        assert_eq!(a.conn.connect, ["tcp/a:1", "tcp/b:2"]);
        let a = train(&["agent", "train", "--horizon", "7", &format!("--config={path}"), "--constrained", "true"]);
        assert_eq!((a.run.horizon, a.run.constrained), (7, true), "the command line wins, before or after --config");
        assert_eq!(a.run.episodes, 10, "flags the file leaves out keep their defaults");
        std::fs::remove_file(p).unwrap();
    }

    #[test]
    fn a_list_is_one_value_of_a_comma_flag_and_the_command_line_replaces_it() {
        let p = file("actor-hidden = [64, 32]\npsi_hidden = [16]\nupdates-per-step = 1\n");
        let path = p.to_str().unwrap();
        let a = train(&["agent", "train", "--config", path]);
        assert_eq!((a.run.actor_hidden, a.run.psi_hidden, a.run.updates_per_step), (vec![64, 32], vec![16], Some(1)));
        let a = train(&["agent", "train", "--config", path, "--actor-hidden", "8"]);
        assert_eq!(a.run.actor_hidden, [8], "the command line replaces the file's list");
        std::fs::remove_file(p).unwrap();
    }

    #[test]
    fn every_flag_of_agent_train_is_explained_in_help() {
        let cmd = crate::Cli::command();
        let train = cmd.find_subcommand("train").unwrap();
        let mut longs = Vec::new();
        for arg in train.get_arguments() {
            let long = arg.get_long().unwrap_or(arg.get_id().as_str()).to_owned();
            let help = arg.get_help().map(|h| h.to_string()).unwrap_or_default();
            assert!(!help.trim().is_empty(), "--{long} has no help");
            longs.push(long);
        }
        for new in [
            "ou-dt",
            "gamma",
            "tau",
            "actor-lr",
            "critic-lr",
            "reward-lr",
            "psi-lr",
            "actor-hidden",
            "critic-hidden",
            "psi-hidden",
            "warmup-steps",
            "updates-per-step",
            "batch",
            "iterations",
        ] {
            assert!(longs.iter().any(|l| l == new), "--{new} is not a flag of agent train");
        }
    }

    #[test]
    fn unknown_keys_and_bad_toml_are_refused_with_the_file_named() {
        let p = file("horizn = 3\n");
        let e = expand(vec!["agent".into(), "train".into(), "--config".into(), p.display().to_string()]).unwrap_err();
        assert!(e.to_string().contains("`horizn` is not a flag of `agent train`"), "{e}");
        std::fs::write(&p, "horizon = = 3").unwrap();
        let e = expand(vec!["agent".into(), "train".into(), "--config".into(), p.display().to_string()]).unwrap_err();
        assert!(e.to_string().starts_with(&format!("config file {}", p.display())), "{e}");
        std::fs::remove_file(p).unwrap();
    }
}
