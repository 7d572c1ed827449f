//! Files that must survive a kill: atomic writes, append-only JSON-lines logs, stable
//! fingerprints, and the readable form of a config file's syntax error. A leaf: nothing
//! here knows about towns, agents or runs.

use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
#[error("{path}: {msg}")]
pub struct StoreError {
    pub path: String,
    pub msg: String,
}

fn err(path: &Path, e: impl std::fmt::Display) -> StoreError {
    StoreError { path: path.display().to_string(), msg: e.to_string() }
}

/// FNV-1a, for seeds and fingerprints that must not change across platforms.
pub fn fnv(text: &str) -> u64 {
    fnv_bytes(text.as_bytes())
}

pub fn fnv_bytes(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// Writes via a temporary file and rename, so a killed run never leaves half a file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".partial");
    let tmp = path.with_file_name(name);
    std::fs::write(&tmp, bytes).map_err(|e| err(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| err(path, e))
}

/// A kill test's hook: with `MJDRIVE_FAILPOINT=NAME@K` in the environment the process
/// aborts (no destructor runs and nothing is flushed, as under kill -9) the K-th time it
/// passes the point `NAME` (`NAME` alone: the first time). Unset, it costs one lookup.
pub fn failpoint(name: &str) {
    use std::sync::OnceLock;
    use std::sync::atomic::{AtomicU64, Ordering};
    static SPEC: OnceLock<Option<(String, u64)>> = OnceLock::new();
    static HITS: AtomicU64 = AtomicU64::new(0);
    let spec = SPEC.get_or_init(|| {
        let v = std::env::var("MJDRIVE_FAILPOINT").ok()?;
        Some(match v.split_once('@') {
            Some((n, k)) => (n.to_string(), k.parse().unwrap_or(1)),
            None => (v, 1),
        })
    });
    if let Some((n, k)) = spec
        && n == name
        && HITS.fetch_add(1, Ordering::SeqCst) + 1 == *k
    {
        eprintln!("failpoint {name}@{k}: aborting");
        std::process::abort();
    }
}

/// Reads an append-only JSON-lines log, dropping a last line cut short by a kill (and
/// rewriting the file without it): that entry's work is simply done again. Any other
/// bad line is an error naming it. A missing file is an empty log.
pub fn read_jsonl<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>, StoreError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(e) => return Err(err(path, e)),
    };
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        match serde_json::from_str::<T>(l) {
            Ok(r) => out.push(r),
            Err(_) if i + 1 == lines.len() && !text.ends_with('\n') => {
                let keep: String = lines[..i].iter().map(|l| format!("{l}\n")).collect();
                write_atomic(path, keep.as_bytes())?;
            }
            Err(e) => return Err(err(path, format!("line {}: {e}", i + 1))),
        }
    }
    Ok(out)
}

/// Appends one JSON line and flushes it to disk.
pub fn append_jsonl<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), StoreError> {
    let line = serde_json::to_string(value).map_err(|e| err(path, e))? + "\n";
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(|e| err(path, e))?;
    f.write_all(line.as_bytes()).and_then(|_| f.sync_data()).map_err(|e| err(path, e))
}

/// The fields in which two serialisable values differ, as "field: A here, B asked" with
/// nested fields dotted (`shard`, `tasks`, `conditions`...).
pub fn field_differences<T: serde::Serialize>(here: &T, asked: &T) -> Vec<String> {
    let (a, b) = (serde_json::to_value(here).unwrap_or_default(), serde_json::to_value(asked).unwrap_or_default());
    let (mut fa, mut fb) = (std::collections::BTreeMap::new(), std::collections::BTreeMap::new());
    flatten("", &a, &mut fa);
    flatten("", &b, &mut fb);
    let keys: std::collections::BTreeSet<&String> = fa.keys().chain(fb.keys()).collect();
    let null = serde_json::Value::Null;
    keys.into_iter()
        .filter_map(|k| {
            let (x, y) = (fa.get(k).unwrap_or(&null), fb.get(k).unwrap_or(&null));
            (x != y).then(|| format!("{k}: {x} here, {y} asked"))
        })
        .collect()
}

/// Leaves of a JSON value by dotted path; arrays stay whole (a list is one setting).
pub fn flatten(prefix: &str, v: &serde_json::Value, out: &mut std::collections::BTreeMap<String, serde_json::Value>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                flatten(&if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") }, x, out);
            }
        }
        x => {
            out.insert(prefix.to_string(), x.clone());
        }
    }
}

/// Line and column (1-based) of a byte offset.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rfind('\n').map(|i| offset - i).unwrap_or(offset + 1);
    (line, col)
}

/// A TOML error on one line: "line L, column C: <parser's reason>: `<the line>`".
pub fn toml_error(text: &str, e: &toml::de::Error) -> String {
    let reason = e.message().trim().replace('\n', " ");
    match e.span() {
        Some(s) => {
            let (line, col) = line_col(text, s.start);
            let src = text.lines().nth(line - 1).unwrap_or("").trim();
            format!("line {line}, column {col}: {reason}: `{src}`")
        }
        None => reason,
    }
}

/// A TOML config file checked by `validate`; the error names the file, and the line,
/// column and field of a syntax or type error.
pub fn load_toml<T: serde::de::DeserializeOwned>(path: &Path, validate: impl Fn(&T) -> Result<(), String>) -> Result<T, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let c: T = toml::from_str(&text).map_err(|e| format!("{}: {}", path.display(), toml_error(&text, &e)))?;
    validate(&c).map_err(|m| format!("{}: {m}", path.display()))?;
    Ok(c)
}

/// The repository root (where Cargo.toml of this crate lives).
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A path as committed results should name it: relative to the repository when it lies
/// inside it, otherwise as given (never a machine's absolute layout for our own files).
pub fn repo_relative(path: &Path) -> String {
    let abs = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    let root = std::fs::canonicalize(repo_root()).unwrap_or_else(|_| repo_root());
    match abs.strip_prefix(&root) {
        Ok(rel) => rel.display().to_string(),
        Err(_) => path.display().to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_errors_name_line_column_reason_and_text() {
        let text = "a = 1\nb = [1, 2\nc = 3\n";
        let e = toml::from_str::<toml::Value>(text).unwrap_err();
        let m = toml_error(text, &e);
        assert!(m.starts_with("line "), "{m}");
        assert!(!m.contains('\n') && m.contains('`'), "{m}");
        assert!(m.len() > "line 2, column 1: ".len() + 5, "a reason is given: {m}");
    }

    #[test]
    fn field_differences_name_each_field_with_both_values() {
        #[derive(serde::Serialize)]
        struct C {
            a: u32,
            b: Vec<u32>,
            c: Option<(u32, u32)>,
        }
        let d = field_differences(&C { a: 1, b: vec![1, 2], c: None }, &C { a: 1, b: vec![2], c: Some((0, 3)) });
        assert_eq!(d, vec!["b: [1,2] here, [2] asked".to_string(), "c: null here, [0,3] asked".to_string()]);
    }

    #[test]
    fn json_logs_read_back_every_float_exactly() {
        // Without serde_json's float_roundtrip, these read back one ulp off, and
        // `bench report --verify` saw differences between episodes.jsonl and frames/.
        for x in [31.20000000000208f64, 0.018321148566542537, 0.1 + 0.2] {
            let back: f64 = serde_json::from_str(&serde_json::to_string(&x).unwrap()).unwrap();
            assert_eq!(back.to_bits(), x.to_bits(), "{x}");
        }
    }

    #[test]
    fn repo_files_are_named_relative_to_the_repository() {
        assert_eq!(repo_relative(&repo_root().join("configs/corl2017.toml")), "configs/corl2017.toml");
        assert_eq!(repo_relative(Path::new("/nonexistent/x.toml")), "/nonexistent/x.toml");
    }
}
