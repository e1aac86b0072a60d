//! File output that never leaves a half-written file: write to a temporary
//! file beside the target, then rename it into place.

use std::io::Write;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
#[error("{path}: cannot write: {source}")]
pub struct WriteError {
    pub path: std::path::PathBuf,
    pub source: std::io::Error,
}

/// The folder `path` is in (`.` for a bare file name).
fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Checks, before a long run, that [`write_atomic`] will be able to write `path`: it is no
/// directory, and a file can be made beside it (one is made and removed).
pub fn check_writable_file(path: &Path) -> Result<(), WriteError> {
    let err = |why: &str| WriteError {
        path: path.to_owned(),
        source: std::io::Error::other(why.to_owned()),
    };
    if path.is_dir() {
        return Err(err("is a directory"));
    }
    let dir = parent_dir(path);
    if !dir.is_dir() {
        return Err(err(&format!(
            "the directory {} does not exist",
            dir.display()
        )));
    }
    let name = path.file_name().ok_or_else(|| err("not a file name"))?;
    let probe = dir.join(format!(
        ".{}.{}.probe",
        name.to_string_lossy(),
        std::process::id()
    ));
    std::fs::File::create(&probe).map_err(|source| WriteError {
        path: path.to_owned(),
        source,
    })?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let err = |source| WriteError {
        path: path.to_owned(),
        source,
    };
    let dir = parent_dir(path);
    let name = path.file_name().ok_or_else(|| {
        err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a file name",
        ))
    })?;
    let tmp = dir.join(format!(
        ".{}.{}.tmp",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(err)
}

/// Serialises `value` as pretty JSON and writes it atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), WriteError> {
    let mut text = serde_json::to_string_pretty(value).map_err(|e| WriteError {
        path: path.to_owned(),
        source: std::io::Error::other(e),
    })?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// The dotted path and value of the first NaN or infinite float in the TOML `text` (none
/// where it does not parse: the typed parse reports that).
pub fn non_finite_in_toml(text: &str) -> Option<(String, f64)> {
    let table = text.parse::<toml::Table>().ok()?;
    first_non_finite(&toml::Value::Table(table), String::new())
}

fn first_non_finite(v: &toml::Value, at: String) -> Option<(String, f64)> {
    match v {
        toml::Value::Float(f) if !f.is_finite() => Some((at, *f)),
        toml::Value::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, x)| first_non_finite(x, format!("{at}[{i}]"))),
        toml::Value::Table(t) => t.iter().find_map(|(k, x)| {
            let field = if at.is_empty() {
                k.clone()
            } else {
                format!("{at}.{k}")
            };
            first_non_finite(x, field)
        }),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp_files() {
        let dir = std::env::temp_dir().join(format!("gazegrasp-io-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let p = dir.join("a.json");
        write_json(&p, &[1, 2]).expect("write");
        write_json(&p, &[3]).expect("overwrite");
        assert_eq!(
            std::fs::read_to_string(&p).expect("read").trim(),
            "[\n  3\n]"
        );
        assert_eq!(std::fs::read_dir(&dir).expect("list").count(), 1);
        let e = write_json(&dir.join("missing/b.json"), &1).expect_err("no such dir");
        assert!(e.to_string().contains("missing/b.json"));
        // The check before a run: a writable place passes and leaves nothing; a folder,
        // or a file in a folder that is not there, does not.
        check_writable_file(&dir.join("c.json")).expect("writable");
        assert_eq!(std::fs::read_dir(&dir).expect("list").count(), 1);
        let e = check_writable_file(&dir).expect_err("a directory");
        assert!(e.to_string().contains("is a directory"), "{e}");
        let e = check_writable_file(&dir.join("missing/c.json")).expect_err("no such dir");
        assert!(e.to_string().contains("missing") && e.to_string().contains("does not exist"));
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }
}
