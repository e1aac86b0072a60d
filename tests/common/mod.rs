//! What the integration tests share: running the binary and scratch folders.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::Command;

/// Runs `gazegrasp` with `args`: exit code, stdout, stderr.
pub fn gazegrasp(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_gazegrasp"))
        .args(args)
        .output()
        .expect("runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A fresh, empty scratch folder for one test.
pub fn tmp(suite: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("gazegrasp-{suite}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// Asserts that `args` fail with a usage error (exit 2) whose message holds every needle,
/// and did not panic.
pub fn fails_with(args: &[&str], needles: &[&str]) {
    let (code, _, err) = gazegrasp(args);
    assert_eq!(code, 2, "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: `{n}` not in: {err}");
    }
}
