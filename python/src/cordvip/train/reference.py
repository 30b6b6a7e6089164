"""Fixtures for the Rust parity tests.

`write_reference`: one fixed observation window and initial noise through the torch EMA policy
(eager), plus the same pipeline through the bundle's ONNX graphs as a self-check. The Rust
policy service must reproduce `action_trajectory` from `inputs` and `initial_noise`.

`write_ddim_fixture`: diffusers' DDIMScheduler, step by step, on random (sample, model_output)
pairs, for the Rust DDIM implementation.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
import torch

from cordvip.train.config import JOINT_DIM
from cordvip.train.export import (
    BundleError,
    build_manifest,
    frame_shape,
    load_policy,
    read_manifest,
)
from cordvip.train.noise_scheduler import SCHEDULER_SETTINGS, make_ddim_scheduler
from cordvip.train.policy import DiffusionPolicy, observation_keys

FIXTURE_SCHEMA_VERSION = 1


def _nested(array: np.ndarray | torch.Tensor) -> list:
    values = array.detach().cpu().numpy() if isinstance(array, torch.Tensor) else array
    return np.asarray(values, dtype=np.float64).tolist()


def random_raw_window(policy: DiffusionPolicy, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Raw observations (batch 1) whose normalized values are U(-1, 1): inside the data range."""
    config = policy.config
    window = {}
    for key in observation_keys(config):
        per_frame = [JOINT_DIM] if key == "joint_state" else frame_shape(config, key)
        shape = [1, config.n_obs_steps, *per_frame]
        normalized = torch.from_numpy(rng.uniform(-1, 1, size=shape).astype(np.float32))
        window[key] = policy.normalizer[key].unnormalize(normalized).numpy()
    return window


def onnx_pipeline(
    bundle_dir: Path,
    manifest: dict[str, Any],
    window: dict[str, np.ndarray],
    initial_noise: np.ndarray,
) -> np.ndarray:
    """The serving pipeline on the bundle's graphs: normalize, encode each frame, fuse, DDIM."""

    def session(name: str) -> ort.InferenceSession:
        path = bundle_dir / manifest["graphs"][name]["file"]
        return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])

    def normalize(key: str, values: np.ndarray) -> np.ndarray:
        entry = manifest["normalizer"][key]
        return (values * np.asarray(entry["scale"]) + np.asarray(entry["offset"])).astype(
            np.float32
        )

    observation = manifest["observation"]
    frames = {
        i["source"]: normalize(i["source"], window[i["source"]][0])
        for i in observation["frame_inputs"]
    }
    if "frame_encoder" in manifest["graphs"]:
        encoder = session("frame_encoder")
        feeds = {i["name"]: frames[i["source"]] for i in observation["frame_inputs"]}
        features = encoder.run(["frame_features"], feeds)[0]
    else:
        (features,) = frames.values()
    joint_states = normalize("joint_state", window["joint_state"][0])
    condition = session("window_fusion").run(
        ["condition"], {"frame_features": features[None], "joint_states": joint_states[None]}
    )[0]
    film_condition = session("condition_film").run(["film_condition"], {"condition": condition})[0]
    denoiser = session("denoiser")
    scheduler = make_ddim_scheduler()
    scheduler.set_timesteps(SCHEDULER_SETTINGS["num_inference_steps"])
    trajectory = torch.from_numpy(initial_noise)
    for t in scheduler.timesteps:
        prediction = denoiser.run(
            ["prediction"],
            {
                "sample": trajectory.numpy(),
                "timestep": np.asarray([int(t)], dtype=np.int64),
                "film_condition": film_condition,
            },
        )[0]
        trajectory = scheduler.step(
            torch.from_numpy(prediction), t, trajectory, eta=SCHEDULER_SETTINGS["eta"]
        ).prev_sample
    action = manifest["normalizer"]["joint_action"]
    return (trajectory.numpy()[0] - np.asarray(action["offset"])) / np.asarray(action["scale"])


def write_reference(
    checkpoint: str | Path, bundle_dir: str | Path, out: str | Path, seed: int
) -> dict[str, Any]:
    """Write the parity fixture of `checkpoint` and the bundle exported from it."""
    policy, run = load_policy(checkpoint)
    bundle_dir = Path(bundle_dir)
    manifest = read_manifest(bundle_dir)
    expected_id = build_manifest(policy, run)["model_id"]
    if manifest["model_id"] != expected_id:
        raise BundleError(
            f"{bundle_dir}: bundle model_id {manifest['model_id']} is not this checkpoint's"
            f" ({expected_id}); export the checkpoint again"
        )
    config = policy.config
    rng = np.random.default_rng(seed)
    window = random_raw_window(policy, rng)
    initial_noise = rng.standard_normal((1, config.horizon, JOINT_DIM)).astype(np.float32)

    obs = {k: torch.from_numpy(v) for k, v in window.items()}
    with torch.no_grad():
        nobs = policy.normalizer.normalize(obs)
        frame_features = policy.obs_encoder.window_features(nobs)
        condition = policy.obs_encoder.fuse_window(frame_features, nobs["joint_state"])
    result = policy.predict_action(obs, torch.from_numpy(initial_noise))
    trajectory = result["action_pred"][0].numpy()
    onnx_trajectory = onnx_pipeline(bundle_dir, manifest, window, initial_noise)
    start = config.n_obs_steps - 1
    fixture = {
        "fixture_schema_version": FIXTURE_SCHEMA_VERSION,
        "model_id": manifest["model_id"],
        "method": config.method,
        "seed": seed,
        # Raw (unnormalized) observation window, oldest frame first: [n_obs][...].
        "inputs": {k: _nested(v[0]) for k, v in window.items()},
        # Initial DDIM sample x_T in normalized action space: [horizon][22].
        "initial_noise": _nested(initial_noise[0]),
        # Intermediates to localise a mismatch: [n_obs][frame_feature_dim], [condition_dim].
        "frame_features": _nested(frame_features[0]),
        "condition": _nested(condition[0]),
        # Torch EMA policy, eager: unnormalized [horizon][22] and the executed slice.
        "action_trajectory": _nested(trajectory),
        "execute_from": start,
        "executed_actions": _nested(result["action"][0]),
        # The same pipeline through onnxruntime here: how close a correct port can get.
        "onnxruntime_max_abs_err": float(np.max(np.abs(onnx_trajectory - trajectory))),
    }
    Path(out).write_text(json.dumps(fixture) + "\n")
    return fixture


def write_ddim_fixture(out: str | Path, seed: int, cases: int) -> dict[str, Any]:
    """Step-by-step DDIM outputs for random initial samples and model outputs.

    Model outputs are drawn from U(-1.5, 1.5) so that clip_sample's [-1, 1] clipping of the
    predicted x0 is exercised.
    """
    rng = np.random.default_rng(seed)
    scheduler = make_ddim_scheduler()
    scheduler.set_timesteps(SCHEDULER_SETTINGS["num_inference_steps"])
    shape = (1, 12, JOINT_DIM)
    fixture_cases = []
    for _ in range(cases):
        initial = rng.standard_normal(shape).astype(np.float32)
        sample = torch.from_numpy(initial)
        steps = []
        for t in scheduler.timesteps:
            model_output = torch.from_numpy(rng.uniform(-1.5, 1.5, size=shape).astype(np.float32))
            out_step = scheduler.step(model_output, t, sample, eta=SCHEDULER_SETTINGS["eta"])
            steps.append(
                {
                    "timestep": int(t),
                    "model_output": _nested(model_output[0]),
                    "pred_original_sample": _nested(out_step.pred_original_sample[0]),
                    "prev_sample": _nested(out_step.prev_sample[0]),
                }
            )
            sample = out_step.prev_sample
        fixture_cases.append({"initial_sample": _nested(initial[0]), "steps": steps})
    fixture = {
        "fixture_schema_version": FIXTURE_SCHEMA_VERSION,
        "scheduler": dict(SCHEDULER_SETTINGS),
        "timestep_spacing": "leading",
        "timesteps": [int(t) for t in scheduler.timesteps],
        # float32, as diffusers computes them; index = training timestep.
        "alphas_cumprod": _nested(scheduler.alphas_cumprod),
        # Used as alpha_cumprod of the step after t = 0 (set_alpha_to_one).
        "final_alpha_cumprod": float(scheduler.final_alpha_cumprod),
        "cases": fixture_cases,
    }
    Path(out).write_text(json.dumps(fixture) + "\n")
    return fixture
