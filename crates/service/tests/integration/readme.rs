//! Every command the README shows, run as a new user would type it, in order.
//!
//! The README's fenced `sh` blocks are read (lines joined at a trailing `\`, `#` comments
//! dropped) and every command in them is run from the repository root through `sh -c`, with
//! three substitutions a test needs and a reader would not notice:
//! - `cargo run --release -- ARGS` runs the `clearance` binary this suite was built with (the
//!   same program, without a second, release build inside the test);
//! - the service's address `localhost:8080` / `127.0.0.1:8080` is the address of the server
//!   this test started (an ephemeral port on 127.0.0.1);
//! - the `serve` command itself starts that server (in a fresh data directory).
//!
//! `cargo test --workspace` is not run from inside the tests it runs: it is checked to be the
//! command `.ci/run` runs. Every other command must exit 0, and what it prints must not be a
//! JSON error answer. `python` blocks run with `$CLEARANCE_PYTHON` (the virtual environment
//! `.ci/run` installs the client into); without it they are reported as not run.

use crate::support::*;
use std::process::Command;

/// The commands of the README's `sh` blocks, in order, continuation lines joined.
fn readme_blocks(lang: &str) -> Vec<String> {
    let text = std::fs::read_to_string(repo_root().join("README.md")).expect("README.md");
    let mut blocks = vec![];
    let mut current: Option<Vec<String>> = None;
    for line in text.lines() {
        let trimmed = line.trim_start();
        match &mut current {
            None if trimmed.starts_with("```")
                && trimmed.trim_start_matches('`').trim() == lang =>
            {
                current = Some(vec![]);
            }
            None => {}
            Some(lines) if trimmed.starts_with("```") => {
                blocks.push(lines.join("\n"));
                current = None;
            }
            Some(lines) => lines.push(line.to_string()),
        }
    }
    blocks
}

/// The commands of the `sh` blocks: comments dropped, continuations joined.
fn readme_commands() -> Vec<String> {
    let mut commands = vec![];
    for block in readme_blocks("sh") {
        let mut pending = String::new();
        for line in block.lines() {
            let line = strip_comment(line);
            let line = line.trim_end();
            if let Some(head) = line.strip_suffix('\\') {
                pending.push_str(head);
                pending.push(' ');
                continue;
            }
            pending.push_str(line);
            let command = pending.trim().to_string();
            pending.clear();
            if !command.is_empty() {
                commands.push(command);
            }
        }
    }
    commands
}

/// A line without its `#` comment (a `#` that starts a word outside quotes).
fn strip_comment(line: &str) -> String {
    let (mut single, mut double) = (false, false);
    let mut previous = ' ';
    for (i, c) in line.char_indices() {
        match c {
            '\'' if !double => single = !single,
            '"' if !single => double = !double,
            '#' if !single && !double && previous.is_whitespace() => {
                return line[..i].to_string();
            }
            _ => {}
        }
        previous = c;
    }
    line.to_string()
}

/// Runs one shell command from the repository root; panics with its output unless it exits 0
/// and prints no JSON error.
fn run_shell(command: &str, original: &str) -> String {
    let out = Command::new("sh")
        .arg("-c")
        .arg(command)
        .current_dir(repo_root())
        .output()
        .expect("sh");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        out.status.success(),
        "README command failed ({}): {original}\nstdout: {stdout}\nstderr: {stderr}",
        out.status
    );
    for line in stdout.lines() {
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(line) {
            assert!(
                v.get("error").is_none(),
                "README command answered an error: {original}\n{line}"
            );
        }
    }
    stdout
}

#[test]
fn every_readme_command_works_as_written() {
    let commands = readme_commands();
    assert!(!commands.is_empty(), "no sh blocks in README.md");
    let binary = env!("CARGO_BIN_EXE_clearance");
    let serve = commands
        .iter()
        .find(|c| c.starts_with("cargo run --release -- serve"))
        .expect("the README says how to run the service");
    let extra: Vec<String> = serve
        .trim_start_matches("cargo run --release -- serve")
        .split_whitespace()
        .map(str::to_string)
        .collect();
    let app = AppOptions {
        args: extra,
        ..AppOptions::default()
    }
    .start();
    let address = app.addr().to_string();
    let ci = std::fs::read_to_string(repo_root().join(".ci/run")).expect(".ci/run");
    let mut ran = 0;
    for command in &commands {
        if command.starts_with("cargo run --release -- serve") {
            continue;
        }
        if command.starts_with("cargo test") {
            assert!(
                ci.lines().any(|l| l.trim() == command),
                ".ci/run does not run the README's test command {command:?}"
            );
            continue;
        }
        let concrete = command
            .replace("cargo run --release --", binary)
            .replace("localhost:8080", &address)
            .replace("127.0.0.1:8080", &address);
        run_shell(&concrete, command);
        ran += 1;
    }
    assert!(ran > 0, "no README command was run");
    let python = std::env::var("CLEARANCE_PYTHON").ok();
    for block in readme_blocks("python") {
        let Some(python) = &python else {
            eprintln!("README python block not run: CLEARANCE_PYTHON is not set");
            continue;
        };
        let code = block
            .replace("http://127.0.0.1:8080", &format!("http://{address}"))
            .replace("http://localhost:8080", &format!("http://{address}"));
        let out = Command::new(python)
            .arg("-c")
            .arg(&code)
            .current_dir(repo_root())
            .output()
            .expect("python");
        assert!(
            out.status.success(),
            "README python block failed:\n{block}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

#[test]
fn comments_and_continuations_are_read_like_a_shell_would() {
    assert_eq!(strip_comment("curl -s x   # a comment"), "curl -s x   ");
    assert_eq!(
        strip_comment("echo '#not' \"# neither\""),
        "echo '#not' \"# neither\""
    );
    assert_eq!(strip_comment("a#b"), "a#b");
}
