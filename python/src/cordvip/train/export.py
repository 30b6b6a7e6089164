"""Export a trained policy to the model bundle (docs/model-bundle.md, schema version 2).

Four graphs, all on normalized inputs, EMA weights:

    frame_encoder.onnx   one frame's clouds -> frame features   (absent for state_dp)
    window_fusion.onnx   [batch, n_obs, F] features + [batch, n_obs, 22] joint states
                         -> condition (+ contact for methods with a contact head)
    condition_film.onnx  condition -> film_condition, the U-Net's step-independent FiLM
                         terms (once per window; see model/conditional_unet1d.py)
    denoiser.onnx        one U-Net call: sample, int64 timestep, film_condition -> prediction

Uses torch.onnx's TorchScript exporter (`dynamo=False`): it needs no extra packages and
exports these plain graphs with a symbolic batch axis directly.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime as ort
import torch
from torch import nn

from cordvip import __version__
from cordvip.train.config import JOINT_DIM, JOINT_NAMES, RunConfig
from cordvip.train.noise_scheduler import SCHEDULER_SETTINGS
from cordvip.train.policy import DiffusionPolicy, normalizer_channels
from cordvip.train.workspace import load_checkpoint_payload

SCHEMA_VERSION = 2
BATCH_AXIS = "batch"
DEFAULT_OPSET = 17
PARITY_TOLERANCE = 1e-5
MANIFEST_FILE = "manifest.json"
# Graph input names of the per-frame sources, and the shape of one frame of each.
FRAME_INPUT_NAMES = {
    "hand_point_cloud": "hand_points",
    "object_point_cloud": "object_points",
    "scene_point_cloud": "scene_points",
    "object_pose": "object_pose",
}
ONNX_DTYPES = {onnx.TensorProto.FLOAT: "float32", onnx.TensorProto.INT64: "int64"}


class BundleError(ValueError):
    """A bundle whose files, manifest or graphs disagree."""


def load_policy(checkpoint: str | Path) -> tuple[DiffusionPolicy, RunConfig]:
    """The EMA policy of a `cordvip-train train` checkpoint, in eval mode on the CPU."""
    payload = load_checkpoint_payload(checkpoint)
    config = RunConfig.from_dict(payload["config"])
    if config.stage != "train":
        raise ValueError(
            f"{checkpoint}: a pretraining checkpoint; export needs a policy checkpoint"
        )
    policy = DiffusionPolicy(config.model)
    policy.load_state_dict(payload["ema"]["model"])
    return policy.eval(), config


def weights_hash(module: nn.Module) -> str:
    digest = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:8]


class FrameEncoderGraph(nn.Module):
    def __init__(self, policy: DiffusionPolicy) -> None:
        super().__init__()
        self.encoder = policy.obs_encoder

    def forward(self, *frame_inputs: torch.Tensor) -> torch.Tensor:
        return self.encoder.encode_frames(*frame_inputs)


class WindowFusionGraph(nn.Module):
    def __init__(self, policy: DiffusionPolicy) -> None:
        super().__init__()
        self.encoder = policy.obs_encoder
        self.contact_head = policy.contact_head

    def forward(
        self, frame_features: torch.Tensor, joint_states: torch.Tensor
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        if self.contact_head is None:
            return self.encoder.fuse_window(frame_features, joint_states)
        streams = self.encoder.streams(frame_features, joint_states)
        return streams.condition(), self.contact_head(streams)


class ConditionFilmGraph(nn.Module):
    def __init__(self, policy: DiffusionPolicy) -> None:
        super().__init__()
        self.unet = policy.model

    def forward(self, condition: torch.Tensor) -> torch.Tensor:
        return self.unet.film_condition(condition)


class DenoiserGraph(nn.Module):
    def __init__(self, policy: DiffusionPolicy) -> None:
        super().__init__()
        self.unet = policy.model

    def forward(
        self, sample: torch.Tensor, timestep: torch.Tensor, film_condition: torch.Tensor
    ) -> torch.Tensor:
        return self.unet.denoise(sample, timestep, film_condition)


def tensor_spec(name: str, shape: list[Any], dtype: str = "float32") -> dict[str, Any]:
    return {"name": name, "shape": [BATCH_AXIS, *shape], "dtype": dtype}


def graph_specs(policy: DiffusionPolicy) -> dict[str, dict[str, Any]]:
    """The manifest's `graphs` table: inputs and outputs of each graph, in graph order."""
    config, encoder = policy.config, policy.obs_encoder
    n_obs, F = config.n_obs_steps, encoder.frame_feature_dim
    graphs: dict[str, dict[str, Any]] = {}
    if config.method != "state_dp":
        graphs["frame_encoder"] = {
            "file": "frame_encoder.onnx",
            "inputs": [
                tensor_spec(FRAME_INPUT_NAMES[s], frame_shape(config, s))
                for s in encoder.frame_sources
            ],
            "outputs": [tensor_spec("frame_features", [F])],
        }
    fusion_outputs = [tensor_spec("condition", [encoder.condition_dim])]
    if policy.contact_head is not None:
        fusion_outputs.append(tensor_spec("contact", [n_obs, config.object_points]))
    graphs["window_fusion"] = {
        "file": "window_fusion.onnx",
        "inputs": [
            tensor_spec("frame_features", [n_obs, F]),
            tensor_spec("joint_states", [n_obs, JOINT_DIM]),
        ],
        "outputs": fusion_outputs,
    }
    film = tensor_spec("film_condition", [policy.model.film_condition_dim])
    graphs["condition_film"] = {
        "file": "condition_film.onnx",
        "inputs": [tensor_spec("condition", [encoder.condition_dim])],
        "outputs": [film],
    }
    trajectory = [config.horizon, JOINT_DIM]
    graphs["denoiser"] = {
        "file": "denoiser.onnx",
        "inputs": [
            tensor_spec("sample", trajectory),
            {"name": "timestep", "shape": [BATCH_AXIS], "dtype": "int64"},
            film,
        ],
        "outputs": [tensor_spec("prediction", trajectory)],
    }
    return graphs


def frame_shape(config: Any, source: str) -> list[int]:
    points = {
        "hand_point_cloud": config.hand_points,
        "object_point_cloud": config.object_points,
        "scene_point_cloud": config.scene_points,
    }
    return [points[source], 3] if source in points else [7]


def build_manifest(policy: DiffusionPolicy, run: RunConfig) -> dict[str, Any]:
    config, encoder = policy.config, policy.obs_encoder
    sources = encoder.frame_sources
    normalizer = {
        key: {
            "scale": policy.normalizer[key].scale.tolist(),
            "offset": policy.normalizer[key].offset.tolist(),
        }
        for key in normalizer_channels(config)
    }
    return {
        "schema_version": SCHEMA_VERSION,
        "model_id": f"{config.method}-{run.preset}-{weights_hash(policy)}",
        "method": config.method,
        "preset": run.preset,
        "created_by": f"cordvip-train {__version__}",
        "observation": {
            "n_obs_steps": config.n_obs_steps,
            "joint_names": list(JOINT_NAMES),
            "hand_points": config.hand_points if "hand_point_cloud" in sources else 0,
            "object_points": config.object_points if "object_point_cloud" in sources else 0,
            "scene_points": config.scene_points if "scene_point_cloud" in sources else 0,
            "hand_sampling_mode": run.hand_sampling_mode,
            **(
                {"scene_crop": run.scene_crop}
                if "scene_point_cloud" in sources and run.scene_crop is not None
                else {}
            ),
            "frame_inputs": [
                {"name": FRAME_INPUT_NAMES[s], "source": s, "shape": frame_shape(config, s)}
                for s in sources
            ],
            "frame_feature_dim": encoder.frame_feature_dim,
            "window_inputs": [
                {
                    "name": "joint_states",
                    "source": "joint_state",
                    "shape": [config.n_obs_steps, JOINT_DIM],
                }
            ],
        },
        "action": {
            "horizon": config.horizon,
            "action_dim": JOINT_DIM,
            "n_action_steps": config.n_action_steps,
            "execute_from": config.n_obs_steps - 1,
        },
        "condition_dim": encoder.condition_dim,
        "film_condition_dim": policy.model.film_condition_dim,
        "normalizer": normalizer,
        "scheduler": dict(SCHEDULER_SETTINGS),
        "graphs": graph_specs(policy),
    }


def example_inputs(spec: dict[str, Any], batch: int, seed: int) -> dict[str, np.ndarray]:
    """Random graph inputs in the normalized range: U(-1, 1) floats, timesteps in [0, T)."""
    rng = np.random.default_rng(seed)
    inputs = {}
    for tensor in spec["inputs"]:
        shape = [batch, *tensor["shape"][1:]]
        if tensor["dtype"] == "int64":
            high = SCHEDULER_SETTINGS["num_train_timesteps"]
            inputs[tensor["name"]] = rng.integers(0, high, size=shape, dtype=np.int64)
        else:
            inputs[tensor["name"]] = rng.uniform(-1, 1, size=shape).astype(np.float32)
    return inputs


def graph_modules(policy: DiffusionPolicy) -> dict[str, nn.Module]:
    return {
        "frame_encoder": FrameEncoderGraph(policy),
        "window_fusion": WindowFusionGraph(policy),
        "condition_film": ConditionFilmGraph(policy),
        "denoiser": DenoiserGraph(policy),
    }


def export_bundle(checkpoint: str | Path, out_dir: str | Path, opset: int = DEFAULT_OPSET) -> dict:
    """Write manifest.json and the graphs, then verify them; returns the verification report."""
    policy, run = load_policy(checkpoint)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    manifest = build_manifest(policy, run)
    modules = graph_modules(policy)
    for name, spec in manifest["graphs"].items():
        inputs = example_inputs(spec, batch=2, seed=0)
        args = tuple(torch.from_numpy(v) for v in inputs.values())
        names = [t["name"] for t in spec["inputs"] + spec["outputs"]]
        with warnings.catch_warnings():
            # The TorchScript exporter announces its deprecation on every call.
            warnings.simplefilter("ignore", category=DeprecationWarning)
            # GroupNorm's batch-size check traces as a constant; harmless, and verify_bundle
            # runs the graphs at another batch size to prove the batch axis stayed symbolic.
            warnings.simplefilter("ignore", category=torch.jit.TracerWarning)
            torch.onnx.export(
                modules[name],
                args,
                str(out_dir / spec["file"]),
                input_names=[t["name"] for t in spec["inputs"]],
                output_names=[t["name"] for t in spec["outputs"]],
                dynamic_axes={n: {0: BATCH_AXIS} for n in names},
                opset_version=opset,
                dynamo=False,
            )
    (out_dir / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
    return verify_bundle(out_dir, policy)


def read_manifest(bundle_dir: str | Path) -> dict[str, Any]:
    path = Path(bundle_dir) / MANIFEST_FILE
    if not path.is_file():
        raise BundleError(f"{bundle_dir}: no {MANIFEST_FILE}")
    manifest = json.loads(path.read_text())
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise BundleError(
            f"{path}: schema_version {manifest.get('schema_version')} is not {SCHEMA_VERSION}"
            " (export the checkpoint again with this version)"
        )
    return manifest


def declared_io(graph: onnx.ModelProto) -> dict[str, list[dict[str, Any]]]:
    """Inputs and outputs of an ONNX graph in the manifest's notation."""

    def describe(value: onnx.ValueInfoProto) -> dict[str, Any]:
        tensor = value.type.tensor_type
        shape = [d.dim_param if d.dim_param else d.dim_value for d in tensor.shape.dim]
        return {
            "name": value.name,
            "shape": shape,
            "dtype": ONNX_DTYPES.get(tensor.elem_type, str(tensor.elem_type)),
        }

    initializers = {i.name for i in graph.graph.initializer}
    return {
        "inputs": [describe(v) for v in graph.graph.input if v.name not in initializers],
        "outputs": [describe(v) for v in graph.graph.output],
    }


def verify_bundle(bundle_dir: str | Path, policy: DiffusionPolicy) -> dict[str, float]:
    """Check the manifest against each graph's declared I/O, then onnxruntime against torch.

    Returns the largest absolute difference per graph output; raises BundleError past
    PARITY_TOLERANCE or on any disagreement of names, shapes or dtypes.
    """
    bundle_dir = Path(bundle_dir)
    manifest = read_manifest(bundle_dir)
    modules = graph_modules(policy)
    report: dict[str, float] = {}
    for name, spec in manifest["graphs"].items():
        path = bundle_dir / spec["file"]
        if not path.is_file():
            raise BundleError(f"{bundle_dir}: graph {name} ({spec['file']}) is missing")
        graph_io = declared_io(onnx.load(str(path)))
        for side in ("inputs", "outputs"):
            if graph_io[side] != spec[side]:
                raise BundleError(
                    f"{path}: graph {side} {graph_io[side]} differ from the manifest's {spec[side]}"
                )
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        # Batch 3 differs from the export's batch 2, which checks the symbolic batch axis.
        inputs = example_inputs(spec, batch=3, seed=1)
        onnx_outputs = session.run(None, inputs)
        with torch.no_grad():
            torch_outputs = modules[name](*(torch.from_numpy(v) for v in inputs.values()))
        if isinstance(torch_outputs, torch.Tensor):
            torch_outputs = (torch_outputs,)
        for tensor, expected, got in zip(spec["outputs"], torch_outputs, onnx_outputs, strict=True):
            error = float(np.max(np.abs(expected.numpy() - got)))
            report[f"{name}.{tensor['name']}"] = error
            if error > PARITY_TOLERANCE:
                raise BundleError(
                    f"{path}: output {tensor['name']} differs from torch by {error:.2e}"
                    f" (tolerance {PARITY_TOLERANCE:.0e})"
                )
    return report
