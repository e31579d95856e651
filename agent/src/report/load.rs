//! Discovering an experiment's runs and reading their metrics CSVs.

use std::cmp::Ordering;
use std::fs;
use std::path::{Path, PathBuf};

use super::{Episode, Experiment, Method, ReportError, Run};

use crate::train::METRICS;

/// Loads the experiment in `dir`.
///
/// `dir/metrics.csv` is one method named after `dir` with one run; otherwise every
/// subdirectory `dir/<method>` is a method whose runs are `dir/<method>/metrics.csv` (one run) or,
/// when that file is absent, `dir/<method>/<run>/metrics.csv`. Directories without metrics are
/// ignored, as are hidden ones. Methods and runs are sorted naturally (`seed2` before `seed10`).
/// A run named after the directory holding its file. Files with no episode yet are listed in
/// [`Experiment::skipped`].
pub fn load(dir: &Path) -> Result<Experiment, ReportError> {
    let mut skipped = Vec::new();
    let mut methods = Vec::new();
    let direct = dir.join(METRICS);
    if direct.is_file() {
        let name = dir_name(dir)?;
        methods.extend(method(name, vec![direct], &mut skipped)?);
    } else {
        for m in subdirs(dir)? {
            let files = run_files(&m)?;
            methods.extend(method(dir_name(&m)?, files, &mut skipped)?);
        }
    }
    if methods.is_empty() {
        return Err(ReportError::NoRuns { dir: dir.to_path_buf() });
    }
    Ok(Experiment { dir: dir.to_path_buf(), methods, skipped })
}

/// A method's metrics files: its own, or else one per run directory.
fn run_files(method_dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
    let own = method_dir.join(METRICS);
    if own.is_file() {
        return Ok(vec![own]);
    }
    Ok(subdirs(method_dir)?.into_iter().map(|d| d.join(METRICS)).filter(|f| f.is_file()).collect())
}

/// Reads a method's runs; `None` when none has an episode.
fn method(name: String, files: Vec<PathBuf>, skipped: &mut Vec<PathBuf>) -> Result<Option<Method>, ReportError> {
    let mut runs = Vec::new();
    for path in files {
        let episodes = read_metrics(&path)?;
        if episodes.is_empty() {
            skipped.push(path);
            continue;
        }
        let run_dir = path.parent().expect("a metrics file lives in a directory");
        runs.push(Run { name: dir_name(run_dir)?, path, episodes });
    }
    Ok((!runs.is_empty()).then_some(Method { name, runs }))
}

/// Reads one metrics CSV by column name.
///
/// An empty file counts as no episodes: `agent train` creates it before the first episode ends.
pub fn read_metrics(path: &Path) -> Result<Vec<Episode>, ReportError> {
    let bytes = fs::read(path).map_err(|source| ReportError::Io { path: path.to_path_buf(), source })?;
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Ok(Vec::new());
    }
    let csv_err = |source| ReportError::Csv { path: path.to_path_buf(), source };
    let mut reader = csv::Reader::from_reader(bytes.as_slice());
    let headers = reader.headers().map_err(csv_err)?;
    // Columns beyond the trainer's are ignored so the format can grow.
    let mut required = Episode::COLUMNS.into_iter().filter(|c| !Episode::OPTIONAL.contains(c));
    if let Some(column) = required.find(|c| !headers.iter().any(|h| h == *c)) {
        return Err(ReportError::MissingColumn { path: path.to_path_buf(), column });
    }
    reader.deserialize().collect::<Result<Vec<Episode>, _>>().map_err(csv_err)
}

/// Visible subdirectories of `dir`, naturally sorted.
fn subdirs(dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
    let io_err = |source| ReportError::Io { path: dir.to_path_buf(), source };
    let mut dirs = Vec::new();
    for entry in fs::read_dir(dir).map_err(io_err)? {
        let path = entry.map_err(io_err)?.path();
        let hidden = path.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with('.'));
        if path.is_dir() && !hidden {
            dirs.push(path);
        }
    }
    dirs.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
    Ok(dirs)
}

/// The last component of `dir`, resolving `.` and `..` so `agent report .` is named sensibly.
fn dir_name(dir: &Path) -> Result<String, ReportError> {
    if let Some(n) = dir.file_name() {
        return Ok(n.to_string_lossy().into_owned());
    }
    let abs = dir.canonicalize().map_err(|source| ReportError::Io { path: dir.to_path_buf(), source })?;
    Ok(abs.file_name().map_or_else(|| abs.to_string_lossy().into_owned(), |n| n.to_string_lossy().into_owned()))
}

/// Compares strings with digit runs taken as numbers, so `seed2` sorts before `seed10`.
fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (mut a, mut b) = (a, b);
    loop {
        match (a.chars().next(), b.chars().next()) {
            (None, None) => return Ordering::Equal,
            (None, Some(_)) => return Ordering::Less,
            (Some(_), None) => return Ordering::Greater,
            (Some(x), Some(y)) if x.is_ascii_digit() && y.is_ascii_digit() => {
                let (na, ra) = split_digits(a);
                let (nb, rb) = split_digits(b);
                let ord = cmp_digits(na, nb);
                if ord != Ordering::Equal {
                    return ord;
                }
                (a, b) = (ra, rb);
            }
            (Some(x), Some(y)) => {
                if x != y {
                    return x.cmp(&y);
                }
                (a, b) = (&a[x.len_utf8()..], &b[y.len_utf8()..]);
            }
        }
    }
}

fn split_digits(s: &str) -> (&str, &str) {
    let end = s.find(|c: char| !c.is_ascii_digit()).unwrap_or(s.len());
    s.split_at(end)
}

/// Compares digit strings by value without parsing, so arbitrarily long runs cannot overflow;
/// equal values with more leading zeros sort later to keep the order total.
fn cmp_digits(a: &str, b: &str) -> Ordering {
    let (ta, tb) = (a.trim_start_matches('0'), b.trim_start_matches('0'));
    ta.len().cmp(&tb.len()).then_with(|| ta.cmp(tb)).then_with(|| a.len().cmp(&b.len()))
}

#[cfg(test)]
mod tests {
    use super::natural_cmp;
    use std::cmp::Ordering;

    #[test]
    fn natural_order() {
        let mut v = vec!["seed10", "seed2", "seed1", "a", "seed02", "b3x", "b3"];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(v, ["a", "b3", "b3x", "seed1", "seed2", "seed02", "seed10"]);
        assert_eq!(natural_cmp("h15", "h5"), Ordering::Greater);
        assert_eq!(natural_cmp("x", "x"), Ordering::Equal);
    }
}
