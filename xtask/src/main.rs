//! `cargo xtask test`: every check CI runs, in the order that fails fastest.
//! Std only, so it builds in seconds on a fresh machine.

use std::process::{Command, ExitCode};
use std::time::Instant;

/// Crates that must stay free of async runtimes, RPC and neural-net
/// runtimes, and what they must not pull in.
const LAYER_RULES: &[(&str, &[&str])] = &[(
    "cordvip-geometry",
    &["tokio", "tonic", "ort", "prost", "hyper"],
)];

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("test") => run_all(),
        Some("layers") => report(check_layers()),
        _ => {
            eprintln!("usage: cargo xtask <test|layers>");
            eprintln!("  test    fmt check, clippy -D warnings, layer rules, all tests");
            eprintln!("  layers  check that library crates keep their dependency rules");
            ExitCode::from(64)
        }
    }
}

/// A named check; `Err` says why it failed.
type Step<'a> = (&'a str, &'a dyn Fn() -> Result<(), String>);

fn run_all() -> ExitCode {
    let steps: &[Step] = &[
        ("cargo fmt --check", &|| {
            cargo(&["fmt", "--all", "--", "--check"])
        }),
        ("layer rules", &check_layers),
        ("cargo clippy", &|| {
            cargo(&[
                "clippy",
                "--workspace",
                "--all-targets",
                "--locked",
                "--",
                "-D",
                "warnings",
            ])
        }),
        ("cargo test", &|| {
            cargo(&["test", "--workspace", "--locked"])
        }),
    ];
    for (name, step) in steps {
        let started = Instant::now();
        eprintln!("==> {name}");
        if let Err(error) = step() {
            eprintln!("xtask: {name} failed: {error}");
            return ExitCode::FAILURE;
        }
        eprintln!("==> {name} ok ({:.0} s)", started.elapsed().as_secs_f64());
    }
    ExitCode::SUCCESS
}

fn report(result: Result<(), String>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("xtask: {error}");
            ExitCode::FAILURE
        }
    }
}

fn cargo(args: &[&str]) -> Result<(), String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
    let status = Command::new(&cargo)
        .args(args)
        .status()
        .map_err(|e| format!("cannot run {cargo}: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("`cargo {}` exited with {status}", args.join(" ")))
    }
}

fn check_layers() -> Result<(), String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
    for (krate, forbidden) in LAYER_RULES {
        let output = Command::new(&cargo)
            .args([
                "tree",
                "--package",
                krate,
                "--edges",
                "normal",
                "--prefix",
                "none",
            ])
            .output()
            .map_err(|e| format!("cannot run cargo tree: {e}"))?;
        if !output.status.success() {
            return Err(format!(
                "cargo tree -p {krate} failed: {}",
                String::from_utf8_lossy(&output.stderr)
            ));
        }
        let tree = String::from_utf8_lossy(&output.stdout);
        for line in tree.lines() {
            let name = line.split_whitespace().next().unwrap_or_default();
            if forbidden.contains(&name) {
                return Err(format!("{krate} must not depend on {name}"));
            }
        }
    }
    Ok(())
}
