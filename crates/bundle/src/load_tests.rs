#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Loading real (tiny) bundles: every refusal names what it refuses.

use std::path::Path;

use crate::manifest::{Dim, MANIFEST_FILE, PredictionType};
use crate::testing::{TinySpec, reference_denoiser, runtime_or_skip, write_manifest};
use crate::{Bundle, BundleError, GraphRole, InputData, Manifest};

fn manifest_value(spec: &TinySpec) -> serde_json::Value {
    serde_json::from_str(&spec.manifest().to_json()).unwrap()
}

fn parse(value: &serde_json::Value) -> Result<Manifest, BundleError> {
    Manifest::parse(&value.to_string(), Path::new("bundle/manifest.json"))
}

fn refusal(value: &serde_json::Value) -> String {
    parse(value).unwrap_err().to_string()
}

#[test]
fn a_written_manifest_reads_back_equal() {
    for spec in [TinySpec::default(), TinySpec::state_based()] {
        let manifest = spec.manifest();
        assert_eq!(parse(&manifest_value(&spec)).unwrap(), manifest);
    }
}

#[test]
fn an_unknown_schema_version_says_which_it_found_and_which_it_knows() {
    let mut value = manifest_value(&TinySpec::default());
    value["schema_version"] = 3.into();
    // A newer writer may add keys; the version refusal must come first.
    value["new_section"] = serde_json::json!({"x": 1});
    let message = refusal(&value);
    assert!(
        message.contains("schema_version 3 is not supported"),
        "{message}"
    );
    assert!(message.contains("knows schema_version 2"), "{message}");
    // A version-1 bundle (one denoiser taking the condition) is refused the same way.
    value["schema_version"] = 1.into();
    let message = refusal(&value);
    assert!(
        message.contains("schema_version 1 is not supported"),
        "{message}"
    );

    value.as_object_mut().unwrap().remove("schema_version");
    let message = refusal(&value);
    assert!(
        message.contains("`schema_version`: is missing"),
        "{message}"
    );
}

#[test]
fn an_unknown_key_is_refused_with_its_path() {
    let mut value = manifest_value(&TinySpec::default());
    value["observation"]["hand_points_v2"] = 3.into();
    let message = refusal(&value);
    assert!(message.contains("observation.hand_points_v2"), "{message}");
    assert!(message.contains("unknown field"), "{message}");

    let mut value = manifest_value(&TinySpec::default());
    value["scheduler"]["timestep_spacing"] = "trailing".into();
    let message = refusal(&value);
    assert!(message.contains("scheduler.timestep_spacing"), "{message}");
}

#[test]
fn mistyped_and_unknown_values_are_refused_with_their_path() {
    let mut value = manifest_value(&TinySpec::default());
    value["scheduler"]["prediction_type"] = "v_prediction".into();
    let message = refusal(&value);
    assert!(message.contains("scheduler.prediction_type"), "{message}");
    assert!(message.contains("v_prediction"), "{message}");

    let mut value = manifest_value(&TinySpec::default());
    value["graphs"]["denoiser"]["inputs"][0]["shape"][0] = "frames".into();
    let message = refusal(&value);
    assert!(
        message.contains("graphs.denoiser.inputs[0].shape[0]"),
        "{message}"
    );
}

#[test]
fn inconsistent_manifests_are_refused_naming_the_key() {
    type Edit = fn(&mut serde_json::Value);
    let cases: Vec<(Edit, &str, &str)> = vec![
        (
            |v| v["observation"]["n_obs_steps"] = 0.into(),
            "observation.n_obs_steps",
            ">= 1",
        ),
        (
            |v| v["action"]["execute_from"] = 5.into(),
            "action.execute_from",
            "exceeds horizon 8",
        ),
        (
            |v| {
                v["normalizer"]["joint_state"]["scale"]
                    .as_array_mut()
                    .unwrap()
                    .pop();
            },
            "normalizer.joint_state.scale",
            "22 values, got 21",
        ),
        (
            |v| v["normalizer"]["hand_point_cloud"]["offset"] = serde_json::json!([0, 0]),
            "normalizer.hand_point_cloud.offset",
            "3 values",
        ),
        (
            |v| v["condition_dim"] = 61.into(),
            "graphs.window_fusion.outputs[0].shape",
            "condition",
        ),
        (
            |v| v["scheduler"]["eta"] = 0.5.into(),
            "scheduler.eta",
            "eta 0",
        ),
        (
            |v| v["scheduler"]["num_inference_steps"] = 0.into(),
            "scheduler.num_inference_steps",
            "1..=100",
        ),
        (
            |v| v["scheduler"]["beta_schedule"] = "cosine".into(),
            "scheduler.beta_schedule",
            "unknown variant",
        ),
        (
            |v| v["scheduler"]["kind"] = "ddpm".into(),
            "scheduler.kind",
            "unknown variant",
        ),
        (
            |v| v["graphs"]["denoiser"]["file"] = "../denoiser.onnx".into(),
            "graphs.denoiser.file",
            "inside the bundle",
        ),
        (
            |v| v["observation"]["joint_names"][0] = "thumb".into(),
            "observation.joint_names",
            "contract order",
        ),
        (
            |v| v["observation"]["frame_inputs"][0]["shape"] = serde_json::json!([15, 3]),
            "observation.frame_inputs[0].shape",
            "[16, 3]",
        ),
        (
            |v| v["graphs"]["denoiser"]["inputs"][1]["dtype"] = "float32".into(),
            "graphs.denoiser.inputs[1].dtype",
            "timestep must be int64",
        ),
        (
            |v| v["film_condition_dim"] = 2.into(),
            "graphs.condition_film.outputs[0].shape",
            "film_condition",
        ),
        (
            |v| v["graphs"]["denoiser"]["inputs"][2]["name"] = "condition".into(),
            "graphs.denoiser.inputs",
            "film_condition",
        ),
        (
            |v| {
                v.as_object_mut().unwrap().remove("film_condition_dim");
            },
            "film_condition_dim",
            "missing field",
        ),
    ];
    for (edit, key, needle) in cases {
        let mut value = manifest_value(&TinySpec::default());
        edit(&mut value);
        let message = refusal(&value);
        assert!(message.contains(&format!("`{key}`")), "{key}: {message}");
        assert!(message.contains(needle), "{key}: {message}");
    }
}

#[test]
fn a_scene_crop_reaches_model_info_and_bad_ones_are_refused() {
    let mut value = manifest_value(&TinySpec::default());
    value["observation"]["scene_crop"] =
        serde_json::json!({"min_m": [-0.4, -0.8, 0.005], "max_m": [0.2, -0.35, 0.5]});
    let message = refusal(&value);
    assert!(message.contains("`observation.scene_crop`"), "{message}");
    assert!(message.contains("takes no scene cloud"), "{message}");

    value["observation"]["scene_points"] = 16.into();
    let info = parse(&value).unwrap().model_info();
    let crop = info.scene_crop.expect("the crop reaches ModelInfo");
    assert_eq!(
        crop.min_m.map(|v| (v.x, v.y, v.z)),
        Some((-0.4, -0.8, 0.005))
    );
    assert_eq!(crop.max_m.map(|v| (v.x, v.y, v.z)), Some((0.2, -0.35, 0.5)));

    value["observation"]["scene_crop"]["max_m"][2] = (-1.0).into();
    let message = refusal(&value);
    assert!(message.contains("`observation.scene_crop`"), "{message}");
    assert!(
        message.contains("axis z needs finite min ≤ max"),
        "{message}"
    );

    value["observation"]["scene_crop"]["max_m"] = serde_json::json!([0.2, -0.35]);
    let message = refusal(&value);
    assert!(
        message.contains("observation.scene_crop.max_m"),
        "{message}"
    );

    // A bundle without the key crops to the paper's box, as before the key existed.
    let info = parse(&manifest_value(&TinySpec::default()))
        .unwrap()
        .model_info();
    assert_eq!(info.scene_crop, None);
}

#[test]
fn a_state_based_bundle_needs_the_object_pose_normalizer() {
    let mut value = manifest_value(&TinySpec::state_based());
    value["normalizer"]
        .as_object_mut()
        .unwrap()
        .remove("object_pose");
    let message = refusal(&value);
    assert!(message.contains("normalizer.object_pose"), "{message}");
}

#[test]
fn a_missing_graph_file_is_named() {
    let dir = tempfile::tempdir().unwrap();
    TinySpec::default().write_bundle(dir.path()).unwrap();
    std::fs::remove_file(dir.path().join("denoiser.onnx")).unwrap();
    let message = Manifest::read_dir(dir.path()).unwrap_err().to_string();
    assert!(message.contains("graph `denoiser`"), "{message}");
    assert!(message.contains("denoiser.onnx is missing"), "{message}");

    let message = Manifest::read_dir(&dir.path().join("nowhere"))
        .unwrap_err()
        .to_string();
    assert!(message.contains(MANIFEST_FILE), "{message}");
}

#[test]
fn a_graph_that_disagrees_with_the_manifest_is_refused_naming_graph_tensor_and_shapes() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // Graphs exported for horizon 4, a manifest that says 8.
    TinySpec {
        horizon: 4,
        n_action_steps: 2,
        ..TinySpec::default()
    }
    .write_graphs(dir.path())
    .unwrap();
    write_manifest(dir.path(), &TinySpec::default().manifest()).unwrap();
    let error = Bundle::load(dir.path(), &runtime).unwrap_err();
    let message = error.to_string();
    assert!(
        matches!(error, BundleError::GraphMismatch { .. }),
        "{message}"
    );
    assert!(message.contains("graph `denoiser`"), "{message}");
    assert!(message.contains("tensor `sample`"), "{message}");
    assert!(message.contains("[\"batch\", 8, 22]"), "{message}");
    assert!(message.contains("[?, 4, 22]"), "{message}");

    // A graph whose batch dimension is fixed cannot be batched.
    let mut manifest = TinySpec::default().manifest();
    TinySpec::default().write_graphs(dir.path()).unwrap();
    manifest.graphs.denoiser.inputs[0].shape[0] = Dim::Fixed(1);
    manifest.graphs.denoiser.outputs[0].shape[0] = Dim::Fixed(1);
    // (The manifest's own check catches that first, by key.)
    write_manifest(dir.path(), &manifest).unwrap();
    let message = Bundle::load(dir.path(), &runtime).unwrap_err().to_string();
    assert!(
        message.contains("graphs.denoiser.inputs[0].shape"),
        "{message}"
    );
}

#[test]
fn a_graph_missing_an_output_the_manifest_lists_is_refused() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    TinySpec {
        with_contact: false,
        ..TinySpec::default()
    }
    .write_graphs(dir.path())
    .unwrap();
    write_manifest(dir.path(), &TinySpec::default().manifest()).unwrap();
    let message = Bundle::load(dir.path(), &runtime).unwrap_err().to_string();
    assert!(
        message.contains("graph `window_fusion`, tensor `contact`"),
        "{message}"
    );
    assert!(message.contains("an output named \"contact\""), "{message}");
}

#[test]
fn a_loaded_bundle_runs_its_graphs_with_checked_outputs() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let spec = TinySpec {
        prediction_type: PredictionType::Sample,
        ..TinySpec::default()
    };
    spec.write_bundle(dir.path()).unwrap();
    let mut bundle = Bundle::load_graphs(
        dir.path(),
        &runtime,
        &[GraphRole::ConditionFilm, GraphRole::Denoiser],
    )
    .unwrap();
    assert!(bundle.frame_encoder.is_none() && bundle.window_fusion.is_none());
    let (batch, h, c) = (2, spec.horizon, spec.condition_dim());
    let sample: Vec<f32> = (0..batch * h * 22)
        .map(|i| (i as f32 * 0.37).sin())
        .collect();
    let condition: Vec<f32> = (0..batch * c)
        .map(|i| (i as f32 * 0.11).cos() * 0.3)
        .collect();
    let film = bundle
        .condition_film
        .as_mut()
        .unwrap()
        .run(
            batch,
            vec![(
                "condition",
                InputData::F32 {
                    shape: vec![batch, c],
                    values: condition.clone(),
                },
            )],
        )
        .unwrap()
        .remove(0);
    assert_eq!(film.shape, [batch, 1]);
    let denoiser = bundle.denoiser.as_mut().unwrap();
    let outputs = denoiser
        .run(
            batch,
            vec![
                (
                    "sample",
                    InputData::F32 {
                        shape: vec![batch, h, 22],
                        values: sample.clone(),
                    },
                ),
                (
                    "timestep",
                    InputData::I64 {
                        shape: vec![batch],
                        values: vec![90, 10],
                    },
                ),
                (
                    "film_condition",
                    InputData::F32 {
                        shape: film.shape.clone(),
                        values: film.values.clone(),
                    },
                ),
            ],
        )
        .unwrap();
    assert_eq!(outputs[0].shape, [batch, h, 22]);
    for (b, t) in [(0usize, 90i64), (1, 10)] {
        let want = reference_denoiser(
            &sample[b * h * 22..(b + 1) * h * 22],
            t,
            &condition[b * c..(b + 1) * c],
        );
        let got = &outputs[0].values[b * h * 22..(b + 1) * h * 22];
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-5, "{g} vs {w}");
        }
    }
    // A wrong input shape is an error, not a panic inside ONNX Runtime.
    let message = denoiser
        .run(
            1,
            vec![
                (
                    "sample",
                    InputData::F32 {
                        shape: vec![1, h, 21],
                        values: vec![0.0; h * 21],
                    },
                ),
                (
                    "timestep",
                    InputData::I64 {
                        shape: vec![1],
                        values: vec![0],
                    },
                ),
                (
                    "film_condition",
                    InputData::F32 {
                        shape: vec![1, 1],
                        values: vec![0.0],
                    },
                ),
            ],
        )
        .unwrap_err()
        .to_string();
    assert!(message.contains("input \"sample\""), "{message}");

    // Loading a second bundle in the same process reuses the environment.
    let again = Bundle::load(dir.path(), &runtime).unwrap();
    assert_eq!(again.library, bundle.library);
}

#[test]
fn a_state_based_bundle_loads_without_a_frame_encoder() {
    let Some(runtime) = runtime_or_skip() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    TinySpec::state_based().write_bundle(dir.path()).unwrap();
    let bundle = Bundle::load(dir.path(), &runtime).unwrap();
    assert!(bundle.frame_encoder.is_none());
    assert!(!bundle.manifest.has_contact());
}
