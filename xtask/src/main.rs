//! `cargo xtask test`: every check CI runs, in the order that fails fastest.
//! Std only, so it builds in seconds on a fresh machine.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::Instant;

mod compose;

/// Where the parity test's tiny model is trained, relative to the root.
const PARITY_DIR: &str = "target/parity";
/// Sizes small enough to train two steps in seconds on one core; the
/// architecture is the full one.
const PARITY_SIZES: &[&str] = &[
    "--points",
    "64",
    "--pointnet-dim",
    "32",
    "--state-embed-dim",
    "16",
    "--attention-ff-dim",
    "64",
    "--contact-head-hidden",
    "64",
    "--coordination-head-hidden",
    "32",
    "--batch-size",
    "4",
    "--steps",
    "2",
    "--no-progress",
];

/// Python sources checked by ruff, relative to the repository root.
const PYTHON_SOURCES: &[&str] = &["python", "crates/geometry/benches", "drivers"];

/// Crates that must stay free of async runtimes, RPC and neural-net
/// runtimes, and what they must not pull in.
const LAYER_RULES: &[(&str, &[&str])] = &[
    (
        "cordvip-geometry",
        &["tokio", "tonic", "ort", "prost", "hyper"],
    ),
    // Robot protocol libraries: real-time loops on their own threads, no
    // RPC or model runtime in the way.
    ("cordvip-rtde", &["tokio", "tonic", "ort", "prost", "hyper"]),
    (
        "cordvip-dynamixel",
        &["tokio", "tonic", "ort", "prost", "hyper"],
    ),
    // Every service links telemetry; it must not bring a model runtime.
    ("cordvip-telemetry", &["ort"]),
];

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("test") => run_all(),
        Some("up") => report(up(&args[1..])),
        Some("layers") => report(check_layers()),
        Some("compose-smoke") => report(compose::prepare_and_smoke(&repository_root())),
        _ => {
            eprintln!("usage: cargo xtask <up|test|layers|compose-smoke>");
            eprintln!("  up      set up (.venv with the training and simulation packages, a");
            eprintln!("          release build) and run the main job, `cordvip up [ARGS]`");
            eprintln!("  test    fmt check, layer rules, the Python env (.venv), ruff, pytest,");
            eprintln!("          clippy -D warnings, cargo test (with ONNX Runtime from .venv)");
            eprintln!("  layers  check that library crates keep their dependency rules");
            eprintln!("  compose-smoke");
            eprintln!("          only the images and the compose smoke test, over the binary");
            eprintln!("          (target/debug/cordvip) and .venv an earlier `test` left");
            ExitCode::from(64)
        }
    }
}

/// A named check; `Err` says why it failed.
type Step<'a> = (&'a str, &'a dyn Fn() -> Result<(), String>);

fn run_all() -> ExitCode {
    let root = repository_root();
    let tally = std::cell::Cell::new(Counts::default());
    let python = root.join(".venv/bin/python");
    let steps: &[Step] = &[
        ("cargo fmt --check", &|| {
            cargo(&["fmt", "--all", "--", "--check"])
        }),
        ("layer rules", &check_layers),
        // The Rust build is CPU-bound, the Python environment and the
        // container images are mostly downloads: side by side they take
        // about as long as the build alone.
        (
            "set-up in parallel: Python environment + ruff, container images, workspace build",
            &|| {
                let images_log = root.join("target/xtask-images.log");
                std::thread::scope(|scope| {
                    let python_env = scope.spawn(|| {
                        python_setup(&root, "train,sim,test")?;
                        ruff(&root)
                    });
                    let images = scope.spawn(|| {
                        std::fs::create_dir_all(root.join("target"))
                            .map_err(|e| format!("target/: {e}"))?;
                        compose::prepare_images(&root, &images_log)
                    });
                    // One build of the workspace with its tests: it also
                    // builds the `cordvip` binary (the CLI's tests need it)
                    // with the features the test run unifies, so the Python
                    // tests, which drive the real services and the edge
                    // agent, and `cargo test` share it.
                    let build = run(&mut cargo_test(&root, &["--no-run"]));
                    let joined = |handle: std::thread::ScopedJoinHandle<'_, Result<(), String>>,
                                  what: &str| {
                        handle
                            .join()
                            .unwrap_or_else(|_| Err(format!("the {what} thread panicked")))
                            .map_err(|e| format!("{what}: {e}"))
                    };
                    let results = [
                        joined(python_env, "Python environment"),
                        joined(images, "container images"),
                        build.map_err(|e| format!("workspace build: {e}")),
                    ];
                    let failures: Vec<String> =
                        results.into_iter().filter_map(Result::err).collect();
                    if failures.is_empty() {
                        Ok(())
                    } else {
                        Err(failures.join("\n"))
                    }
                })
            },
        ),
        ("pytest", &|| {
            let counts = counted(
                Command::new(&python)
                    .args(["-m", "pytest", "-q", "python/tests"])
                    .env("CORDVIP_REQUIRE_BINARY", "1")
                    .current_dir(&root),
                pytest_counts,
            )?;
            tally.set(tally.get() + counts);
            Ok(())
        }),
        ("tiny model for the parity test", &|| parity_bundle(&root)),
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
            let counts = counted(&mut cargo_test(&root, &[]), libtest_counts)?;
            tally.set(tally.get() + counts);
            Ok(())
        }),
        ("k8s manifests", &|| compose::k8s_manifests(&root)),
        ("compose smoke test", &|| compose::smoke(&root)),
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

/// Runs a test runner, echoing its output, and sums the summary lines
/// `parse` recognises.
fn counted(command: &mut Command, parse: fn(&str) -> Option<Counts>) -> Result<Counts, String> {
    let mut child = command
        .stdout(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot run {command:?}: {e}"))?;
    let mut counts = Counts::default();
    if let Some(stdout) = child.stdout.take() {
        for line in BufReader::new(stdout).lines() {
            let line = line.map_err(|e| format!("reading test output: {e}"))?;
            println!("{line}");
            if let Some(found) = parse(&line) {
                counts = counts + found;
            }
        }
    }
    let status = child
        .wait()
        .map_err(|e| format!("waiting for {command:?}: {e}"))?;
    if status.success() {
        Ok(counts)
    } else {
        Err(format!("{command:?} exited with {status}"))
    }
}

fn run(command: &mut Command) -> Result<(), String> {
    let status = command
        .status()
        .map_err(|e| format!("cannot run {command:?}: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("{command:?} exited with {status}"))
    }
}

fn cargo_path() -> String {
    std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned())
}

/// The workspace root: xtask lives one folder below it.
fn repository_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
}

/// The main job: everything it needs set up, then `cordvip up` with the
/// caller's arguments.
fn up(args: &[String]) -> Result<(), String> {
    let root = repository_root();
    python_setup(&root, "train,sim")?;
    cargo(&["build", "--release", "--locked", "-p", "cordvip"])?;
    run(Command::new(root.join("target/release/cordvip"))
        .arg("up")
        .args(args)
        .current_dir(&root))
}

/// The project's Python environment, made on first use: `.venv` at the
/// repository root with the `cordvip` package and the given extras.
fn python_setup(root: &Path, extras: &str) -> Result<PathBuf, String> {
    let venv = root.join(".venv");
    let python = venv.join("bin").join("python");
    if !python.exists() {
        run(Command::new("python3").args(["-m", "venv"]).arg(&venv))?;
    }
    run(Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "--editable",
        ])
        .arg(format!("{}[{extras}]", root.join("python").display())))?;
    Ok(python)
}

/// Trains a tiny CordViP model for two steps on synthetic data, exports
/// its bundle and writes the PyTorch reference actions, for the Rust
/// services' parity test.
fn parity_bundle(root: &Path) -> Result<(), String> {
    let dir = root.join(PARITY_DIR);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let train = root.join(".venv/bin/cordvip-train");
    let step = |args: &[&str], sizes: bool| {
        let mut command = Command::new(&train);
        command.args(args).current_dir(&dir);
        if sizes {
            command.args(PARITY_SIZES);
        }
        run(&mut command)
    };
    step(
        &[
            "synthetic-data",
            "--out",
            "data.zarr",
            "--episodes",
            "3",
            "--frames",
            "16",
            "--points",
            "64",
        ],
        false,
    )?;
    step(&["pretrain", "--data", "data.zarr", "--out", "pre"], true)?;
    step(
        &[
            "train",
            "--data",
            "data.zarr",
            "--out",
            "pol",
            "--pretrained",
            "pre/encoder.pt",
            "--down-dims",
            "32,64,128",
        ],
        true,
    )?;
    step(
        &[
            "export",
            "--checkpoint",
            "pol/checkpoint.pt",
            "--out",
            "bundle",
        ],
        false,
    )?;
    step(
        &[
            "reference",
            "--checkpoint",
            "pol/checkpoint.pt",
            "--bundle",
            "bundle",
            "--out",
            "ref.json",
            "--seed",
            "0",
        ],
        false,
    )
}

/// The ONNX Runtime library the onnxruntime wheel ships, for ort's
/// `load-dynamic`.
fn onnxruntime_library(venv: &Path) -> Result<PathBuf, String> {
    let lib = venv.join("lib");
    let entries = std::fs::read_dir(&lib).map_err(|e| format!("{}: {e}", lib.display()))?;
    for entry in entries.flatten() {
        let capi = entry.path().join("site-packages/onnxruntime/capi");
        if let Ok(files) = std::fs::read_dir(&capi) {
            for file in files.flatten() {
                let name = file.file_name();
                if name.to_string_lossy().starts_with("libonnxruntime.so.") {
                    return Ok(file.path());
                }
            }
        }
    }
    Err(format!("no libonnxruntime.so.* under {}", lib.display()))
}

/// Reads pytest's closing line: `12 passed, 1 skipped in 3.21s`.
fn pytest_counts(line: &str) -> Option<Counts> {
    let line = line.trim().trim_matches('=').trim();
    if !line.contains(" in ") {
        return None;
    }
    let mut counts = Counts::default();
    let mut found = false;
    for part in line.split(" in ").next()?.split(',') {
        let mut words = part.split_whitespace();
        let (Some(number), Some(label)) = (words.next(), words.next()) else {
            continue;
        };
        let Ok(n) = number.parse::<u64>() else {
            continue;
        };
        found = true;
        match label {
            "passed" => counts.passed += n,
            "failed" | "error" | "errors" => counts.failed += n,
            "skipped" | "deselected" | "xfailed" => counts.skipped += n,
            _ => {}
        }
    }
    found.then_some(counts)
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
    run(&mut cargo_command(args))
}

/// `cargo test` over the workspace as CI runs it. The build step runs it
/// with `--no-run` before `.venv` exists, which changes nothing: with
/// `load-dynamic` no build script reads where ONNX Runtime is.
fn cargo_test(root: &Path, extra: &[&str]) -> Command {
    let mut command = cargo_command(&["test", "--workspace", "--locked"]);
    command
        .args(extra)
        .env("CORDVIP_TEST_BUNDLE", root.join(PARITY_DIR).join("bundle"))
        .env(
            "CORDVIP_TEST_REFERENCE",
            root.join(PARITY_DIR).join("ref.json"),
        )
        // In CI an ONNX Runtime test must run, not skip.
        .env("CORDVIP_REQUIRE_ORT", "1")
        // The official robot SDKs and the simulated cell are installed in
        // .venv: the protocol-peer tests must run, not skip.
        .env("CORDVIP_REQUIRE_PEERS", "1");
    if let Ok(ort) = onnxruntime_library(&root.join(".venv")) {
        command.env("ORT_DYLIB_PATH", ort);
    }
    command
}

/// ruff's lint and format checks over the Python sources.
fn ruff(root: &Path) -> Result<(), String> {
    let ruff = root.join(".venv/bin/ruff");
    run(Command::new(&ruff)
        .arg("check")
        .args(PYTHON_SOURCES)
        .current_dir(root))?;
    run(Command::new(&ruff)
        .args(["format", "--check"])
        .args(PYTHON_SOURCES)
        .current_dir(root))
}

/// A cargo child of the test run. Incremental caches would only be read
/// by the next edit-compile cycle, not by this one-shot run, and they
/// doubled the disk `target/` takes.
fn cargo_command(args: &[&str]) -> Command {
    let mut command = Command::new(cargo_path());
    command.args(args).env("CARGO_INCREMENTAL", "0");
    command
}

fn check_layers() -> Result<(), String> {
    for (krate, forbidden) in LAYER_RULES {
        let output = Command::new(cargo_path())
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

    #[test]
    fn reads_pytest_summaries() {
        let c = pytest_counts("===== 12 passed, 2 skipped, 1 failed in 3.21s =====").unwrap();
        assert_eq!((c.passed, c.failed, c.skipped), (12, 1, 2));
        let c = pytest_counts("40 passed in 61.07s (0:01:01)").unwrap();
        assert_eq!(c.passed, 40);
        assert!(pytest_counts("collected 40 items").is_none());
        assert!(pytest_counts("tests/train/test_x.py ....").is_none());
    }
}
