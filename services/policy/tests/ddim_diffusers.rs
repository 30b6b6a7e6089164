//! The Rust DDIM against diffusers' own `DDIMScheduler`, step by step.
//!
//! The fixture `tests/fixtures/ddim_diffusers.json` is written by the
//! training package (diffusers 0.43 in the project venv) and committed.
//! Regenerate it from the repository root with
//!
//! ```text
//! .venv/bin/cordvip-train ddim-fixture --cases 1 --seed 0 \
//!     --out services/policy/tests/fixtures/ddim_diffusers.json
//! ```
//!
//! Layout read here (fixture_schema_version 1): `scheduler` (the manifest's
//! scheduler section), `timesteps`, `alphas_cumprod`, `final_alpha_cumprod`
//! and `cases`, each with `initial_sample` (12 x 22) and `steps`: per
//! inference step `timestep`, `model_output`, `pred_original_sample`,
//! `prev_sample`. Each step is checked from diffusers' own input sample, so
//! an error shows at the step that makes it.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use cordvip_bundle::manifest::{DdimDirection, SchedulerConfig};
use cordvip_policy::ddim::Ddim;
use serde_json::Value;

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/ddim_diffusers.json"
);
const TOLERANCE: f32 = 1e-6;

/// Flattens nested arrays of numbers, row-major.
fn floats(value: &Value) -> Vec<f32> {
    match value {
        Value::Array(items) => items.iter().flat_map(floats).collect(),
        other => vec![other.as_f64().expect("a number") as f32],
    }
}

fn max_error(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// The committed fixture and its scheduler section; current diffusers
/// uses the published DDIM direction term, so the fixture states that.
fn load() -> Option<(Value, SchedulerConfig)> {
    assert!(
        Path::new(FIXTURE).is_file(),
        "{FIXTURE} is missing; see this file's header to regenerate it"
    );
    let fixture: Value = serde_json::from_str(&std::fs::read_to_string(FIXTURE).unwrap()).unwrap();
    assert_eq!(
        fixture["fixture_schema_version"], 1,
        "unknown fixture layout"
    );
    let scheduler = serde_json::from_value(fixture["scheduler"].clone()).unwrap();
    Some((fixture, scheduler))
}

/// Worst per-step error of `variant` over every case and step.
fn worst_step_error(fixture: &Value, ddim: &Ddim) -> f32 {
    let mut worst = 0.0f32;
    for case in fixture["cases"].as_array().unwrap() {
        let mut input = floats(&case["initial_sample"]);
        for step in case["steps"].as_array().unwrap() {
            let t = step["timestep"].as_i64().unwrap();
            let want = floats(&step["prev_sample"]);
            let mut got = input.clone();
            ddim.step(&floats(&step["model_output"]), t, &mut got);
            worst = worst.max(max_error(&got, &want));
            input = want;
        }
    }
    worst
}

#[test]
fn schedule_and_timesteps_match_diffusers() {
    let Some((fixture, scheduler)) = load() else {
        return;
    };
    let ddim = Ddim::new(&scheduler).unwrap();
    let alphas = floats(&fixture["alphas_cumprod"]);
    assert!(max_error(ddim.alphas_cumprod(), &alphas) <= TOLERANCE);
    assert_eq!(fixture["final_alpha_cumprod"].as_f64(), Some(1.0));
    let timesteps: Vec<i64> = fixture["timesteps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_i64().unwrap())
        .collect();
    assert_eq!(ddim.timesteps(), timesteps.as_slice());
}

#[test]
fn every_step_matches_diffusers() {
    let Some((fixture, scheduler)) = load() else {
        return;
    };
    assert_eq!(scheduler.ddim_direction, DdimDirection::PredictedEpsilon);
    let ddim = Ddim::new(&scheduler).unwrap();
    let worst = worst_step_error(&fixture, &ddim);
    assert!(worst <= TOLERANCE, "max error {worst}");
    // prediction_type sample: diffusers' x0 is the clipped model output.
    for case in fixture["cases"].as_array().unwrap() {
        for step in case["steps"].as_array().unwrap() {
            let clipped: Vec<f32> = floats(&step["model_output"])
                .iter()
                .map(|v| v.clamp(-1.0, 1.0))
                .collect();
            assert_eq!(
                max_error(&clipped, &floats(&step["pred_original_sample"])),
                0.0
            );
        }
    }
}

#[test]
fn the_old_diffusers_direction_term_is_a_different_sampler() {
    // The fixture's model outputs reach outside [-1, 1], where the two
    // variants part; this guards against the variants silently merging.
    let Some((fixture, scheduler)) = load() else {
        return;
    };
    let old = Ddim::new(&SchedulerConfig {
        ddim_direction: DdimDirection::ModelOutput,
        ..scheduler
    })
    .unwrap();
    assert!(worst_step_error(&fixture, &old) > 1e-3);
}
