//! `cargo xtask test`: every check CI runs, in the order that fails fastest.
//! Std only, so it builds in seconds on a fresh machine.

use std::io::{BufRead, BufReader};
use std::process::{Command, ExitCode, Stdio};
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
    let tally = std::cell::Cell::new(Counts::default());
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
            let counts = cargo_test(&["test", "--workspace", "--locked"])?;
            tally.set(tally.get() + counts);
            Ok(())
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
    let total = tally.get();
    // One closing line over every runner, in the plain form CI reads.
    println!(
        "tests: {} passed, {} failed, {} skipped",
        total.passed, total.failed, total.skipped
    );
    ExitCode::SUCCESS
}

/// Test counts summed over runners.
#[derive(Debug, Default, Clone, Copy)]
struct Counts {
    passed: u64,
    failed: u64,
    skipped: u64,
}

impl std::ops::Add for Counts {
    type Output = Counts;
    fn add(self, other: Counts) -> Counts {
        Counts {
            passed: self.passed + other.passed,
            failed: self.failed + other.failed,
            skipped: self.skipped + other.skipped,
        }
    }
}

/// Reads a libtest summary line: `test result: ok. 3 passed; 0 failed; 1 ignored; ...`.
fn libtest_counts(line: &str) -> Option<Counts> {
    let rest = line.strip_prefix("test result: ")?;
    let mut counts = Counts::default();
    for part in rest.split(';') {
        let mut words = part.split_whitespace().rev();
        let (Some(label), Some(number)) = (words.next(), words.next()) else {
            continue;
        };
        let Ok(n) = number.parse::<u64>() else {
            continue;
        };
        match label {
            "passed" => counts.passed += n,
            "failed" => counts.failed += n,
            "ignored" => counts.skipped += n,
            _ => {}
        }
    }
    Some(counts)
}

/// Runs `cargo test`, echoing its output, and sums its summary lines.
fn cargo_test(args: &[&str]) -> Result<Counts, String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
    let mut child = Command::new(&cargo)
        .args(args)
        .stdout(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot run {cargo}: {e}"))?;
    let mut counts = Counts::default();
    if let Some(stdout) = child.stdout.take() {
        for line in BufReader::new(stdout).lines() {
            let line = line.map_err(|e| format!("reading cargo test output: {e}"))?;
            println!("{line}");
            if let Some(found) = libtest_counts(&line) {
                counts = counts + found;
            }
        }
    }
    let status = child
        .wait()
        .map_err(|e| format!("waiting for cargo test: {e}"))?;
    if status.success() {
        Ok(counts)
    } else {
        Err(format!("`cargo {}` exited with {status}", args.join(" ")))
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_libtest_summaries() {
        let c = libtest_counts(
            "test result: ok. 55 passed; 2 failed; 3 ignored; 0 measured; 0 filtered out; finished in 0.87s",
        )
        .unwrap();
        assert_eq!((c.passed, c.failed, c.skipped), (55, 2, 3));
        assert!(libtest_counts("running 4 tests").is_none());
    }
}
