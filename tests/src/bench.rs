//! What the benchmarks share: the bench bundle of a preset.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The repository checkout the tests crate sits in.
pub fn repository_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the tests crate sits in the repository")
        .to_owned()
}

/// The bundle of `preset` in `target/bench/<preset>` and the checkpoint
/// it was exported from: trained one step on synthetic data and exported,
/// unless already done (timing does not depend on the weights' values).
pub fn bench_bundle(preset: &str, root: &Path) -> (PathBuf, PathBuf) {
    let dir = root.join("target/bench").join(preset);
    let bundle = dir.join("bundle");
    let checkpoint = dir.join("pol/checkpoint.pt");
    if bundle.join("manifest.json").is_file() && checkpoint.is_file() {
        return (bundle, checkpoint);
    }
    std::fs::create_dir_all(&dir).unwrap();
    let train = root.join(".venv/bin/cordvip-train");
    let step = |args: &[&str]| {
        eprintln!("bench setup: cordvip-train {}", args.join(" "));
        let status = Command::new(&train)
            .args(args)
            .current_dir(&dir)
            .status()
            .expect("run cordvip-train (run `cargo xtask test` once to create .venv)");
        assert!(status.success(), "cordvip-train {args:?} failed");
    };
    step(&[
        "synthetic-data",
        "--out",
        "data.zarr",
        "--episodes",
        "2",
        "--frames",
        "16",
    ]);
    step(&[
        "train",
        "--data",
        "data.zarr",
        "--out",
        "pol",
        "--preset",
        preset,
        // Untrained weights time the same as pretrained ones; the method
        // that needs no encoder checkpoint has the same graphs.
        "--method",
        "cordvip_no_pretrain",
        "--steps",
        "1",
        "--batch-size",
        "2",
        "--no-progress",
    ]);
    step(&[
        "export",
        "--checkpoint",
        "pol/checkpoint.pt",
        "--out",
        "bundle",
    ]);
    (bundle, checkpoint)
}

/// [`cordvip_telemetry::percentile`] for the benches' tables: NaN, printed
/// as such, when a row has no samples.
pub fn percentile(sorted: &[f64], fraction: f64) -> f64 {
    cordvip_telemetry::percentile(sorted, fraction).unwrap_or(f64::NAN)
}
