//! Typed configuration errors (ARCHITECTURE.md "Configuration": a bad file fails before anything
//! moves, naming the key, the value and the rule).

use std::fmt;
use std::path::PathBuf;

/// One broken validation rule: `key = value: rule`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Violation {
    /// Dotted key path, e.g. `executor.rate_hz` or `markers[2].id`.
    pub key: String,
    /// The offending value as written in TOML syntax (approximately).
    pub value: String,
    /// The rule, e.g. `must be in 1..=5000`.
    pub rule: String,
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} = {}: {}", self.key, self.value, self.rule)
    }
}

/// Why a configuration could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax or type error (unknown key, wrong type, bad enum value ...).
    #[error("{}{key} (line {line}, column {column}): {message}", path_prefix(.path))]
    Parse {
        path: Option<PathBuf>,
        /// Dotted key path of the offending item (best effort from the error span;
        /// `<document>` when the error has no location).
        key: String,
        line: usize,
        column: usize,
        message: String,
    },
    /// The file parsed, but values break validation rules (all of them are listed).
    #[error("{}invalid configuration: {}", path_prefix(.path), join_violations(.violations))]
    Invalid {
        path: Option<PathBuf>,
        violations: Vec<Violation>,
    },
    /// The effective configuration could not be serialised (should not happen).
    #[error("cannot serialise config: {0}")]
    Serialize(String),
}

impl ConfigError {
    /// The violated rules (empty for I/O and parse errors).
    pub fn violations(&self) -> &[Violation] {
        match self {
            ConfigError::Invalid { violations, .. } => violations,
            _ => &[],
        }
    }
    /// The dotted key(s) this error names.
    pub fn keys(&self) -> Vec<&str> {
        match self {
            ConfigError::Invalid { violations, .. } => {
                violations.iter().map(|v| v.key.as_str()).collect()
            }
            ConfigError::Parse { key, .. } => vec![key.as_str()],
            _ => Vec::new(),
        }
    }
    pub(crate) fn with_path(mut self, p: PathBuf) -> Self {
        match &mut self {
            ConfigError::Parse { path, .. } | ConfigError::Invalid { path, .. } => *path = Some(p),
            _ => {}
        }
        self
    }
}

fn path_prefix(p: &Option<PathBuf>) -> String {
    match p {
        Some(p) => format!("{}: ", p.display()),
        None => String::new(),
    }
}

fn join_violations(v: &[Violation]) -> String {
    let parts: Vec<String> = v.iter().map(|x| x.to_string()).collect();
    parts.join("; ")
}

/// Converts a `toml` deserialisation error into [`ConfigError::Parse`], recovering the dotted key
/// path from the error span and the source text.
pub(crate) fn parse_error(src: &str, err: &toml::de::Error) -> ConfigError {
    let (key, line, column) = match err.span() {
        Some(span) => {
            let (line, column) = line_col(src, span.start);
            (key_path_at(src, span.start), line, column)
        }
        None => ("<document>".to_string(), 0, 0),
    };
    ConfigError::Parse {
        path: None,
        key,
        line,
        column,
        message: err.message().trim().to_string(),
    }
}

fn line_col(src: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(src.len());
    let before = &src[..floor_char_boundary(src, offset)];
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

fn floor_char_boundary(s: &str, mut i: usize) -> usize {
    while i > 0 && !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

/// Best-effort dotted key path at byte `offset`: the last `[table]` / `[[array]]` header before
/// the offset (array headers get their index `[n]`) plus the key of the line holding the offset.
/// Handles the flat layout the shipped config files use; inline tables give the outer key.
pub(crate) fn key_path_at(src: &str, offset: usize) -> String {
    let offset = floor_char_boundary(src, offset.min(src.len()));
    let mut table = String::new();
    let mut array_counts: std::collections::HashMap<String, usize> = Default::default();
    let mut pos = 0usize;
    let mut line_key: Option<String> = None;
    for raw in src.split_inclusive('\n') {
        let start = pos;
        pos += raw.len();
        let line = strip_comment(raw).trim();
        let is_target = offset >= start && (offset < pos || pos == src.len());
        if let Some(h) = line.strip_prefix("[[").and_then(|l| l.strip_suffix("]]")) {
            let name = h.trim().to_string();
            let n = array_counts.entry(name.clone()).or_insert(0);
            table = format!("{}[{}]", name, *n);
            *n += 1;
            if is_target {
                return table;
            }
        } else if let Some(h) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            table = h.trim().to_string();
            if is_target {
                return table;
            }
        } else if is_target {
            if let Some((k, _)) = line.split_once('=') {
                line_key = Some(k.trim().trim_matches('"').to_string());
            }
            break;
        }
    }
    match (table.is_empty(), line_key) {
        (true, Some(k)) => k,
        (false, Some(k)) => format!("{table}.{k}"),
        (false, None) => table,
        (true, None) => "<document>".to_string(),
    }
}

fn strip_comment(line: &str) -> &str {
    // Good enough for keys and headers: a '#' outside quotes starts a comment.
    let mut in_str = false;
    for (i, c) in line.char_indices() {
        match c {
            '"' => in_str = !in_str,
            '#' if !in_str => return &line[..i],
            _ => {}
        }
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_path_uses_table_and_array_index() {
        let src = "a = 1\n[executor]\nrate_hz = 0\n[[markers]]\nid = 1\n[[markers]]\nid = 2 # x\n";
        let off = src.find("rate_hz").unwrap();
        assert_eq!(key_path_at(src, off + 3), "executor.rate_hz");
        let off = src.rfind("id = 2").unwrap();
        assert_eq!(key_path_at(src, off + 5), "markers[1].id");
        assert_eq!(key_path_at(src, 1), "a");
    }
}
