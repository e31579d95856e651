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
    let table: toml::Table =
        text.parse().map_err(|e| ConfigError::File { path: p.clone(), message: format!("{e}") })?;
    let mut out = Vec::new();
    for (key, value) in table {
        let long = key.replace('_', "-");
        let arg = cmd.get_arguments().find(|a| a.get_long() == Some(long.as_str()) && long != "config");
        let Some(arg) = arg else {
            return Err(ConfigError::Unknown { path: p, key, command: command.to_owned() });
        };
        let values = match value {
            toml::Value::Array(items) => items,
            v => vec![v],
        };
        for v in values {
            let text = match v {
                toml::Value::String(s) => s,
                other => other.to_string(),
            };
            match arg.get_action().takes_values() {
                true => out.extend([format!("--{long}"), text]),
                // A switch: `resume = true` sets it, `false` leaves it off.
                false if text == "true" => out.push(format!("--{long}")),
                false => {}
            }
        }
    }
    Ok(out)
}
