//! The Python client's pytest suite (`clients/python/tests`) against this build's `clearance`
//! binary, so that `cargo test --workspace` (the README's test command) runs it too.
//!
//! `$CLEARANCE_PYTHON` names a Python with the client and pytest installed (`.ci/run` makes a
//! virtual environment with `pip install ./clients/python pytest`). Without it the test fails
//! under `CI` (so CI cannot skip the suite silently) and otherwise says it was not run.

use crate::support::repo_root;
use std::process::Command;

/// Whether `CI` is set to a true value (`true`, `1`, `yes`), as CI services set it.
fn in_ci() -> bool {
    std::env::var("CI")
        .is_ok_and(|v| matches!(v.trim().to_ascii_lowercase().as_str(), "true" | "1" | "yes"))
}

#[test]
fn python_client_suite_passes_against_the_real_server() {
    let Some(python) = std::env::var_os("CLEARANCE_PYTHON").filter(|p| !p.is_empty()) else {
        assert!(
            !in_ci(),
            "CLEARANCE_PYTHON is not set under CI: the Python client's suite would be skipped \
             (.ci/run sets it to a virtual environment with the client and pytest)"
        );
        eprintln!(
            "python client suite not run: CLEARANCE_PYTHON is not set (a python with \
             `pip install ./clients/python pytest`)"
        );
        return;
    };
    let out = Command::new(&python)
        .args([
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "clients/python/tests",
        ])
        .current_dir(repo_root())
        .env("CLEARANCE_BIN", env!("CARGO_BIN_EXE_clearance"))
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .unwrap_or_else(|e| panic!("running {python:?} -m pytest: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "the Python client's suite failed ({}):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains(" passed"), "pytest ran no test:\n{stdout}");
}
