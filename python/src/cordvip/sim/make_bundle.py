"""`cordvip-sim make-bundle`: from nothing to a trained model bundle in one command.

    DIR/data.zarr          expert demonstrations, clouds and contact maps by the point-cloud
                           service: recorded in-process (cordvip.sim.demos, the default) or
                           through the edge agent (--record-via edge, cordvip.sim.edge_demos)
    DIR/record-logs/       with --record-via edge: each agent run's log and report
    DIR/pretrain/          encoder pretraining (methods that have the stage)
    DIR/train/             diffusion policy training
    DIR/bundle/            manifest.json + ONNX graphs (docs/model-bundle.md)
    DIR/make-bundle.json   every parameter and seed, and each stage's figures; rewritten after
                           each stage, so a run that stopped says how far it got

The dataset's clouds are made at the model's point counts, so that no cloud is cut to a
prefix: with two objects a prefix would keep the moved object's points and drop the static one.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import json
import os
import platform
import shlex
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import torch

from cordvip import __version__
from cordvip.sim.demos import (
    DEFAULT_STATIC_OBJECT_POINTS,
    EXTRA_DEMO_SEED_OFFSETS,
    RECORD_VIA,
    REPOSITORY_ROOT,
    CloudSettings,
    DemoError,
    Log,
    build_dataset,
    find_cordvip_binary,
    record_demos,
)
from cordvip.sim.edge_demos import record_dataset_via_edge
from cordvip.sim.expert import ACTION_SOURCES, Grasp
from cordvip.sim.tasks import TASKS
from cordvip.train.cli import MODEL_FLAGS, TRAIN_FLAGS, run_config_from_args
from cordvip.train.config import preset_configs
from cordvip.train.dataset.synthetic import ACTION_LOOKAHEAD_FRAMES
from cordvip.train.export import export_bundle, read_manifest
from cordvip.train.workspace import CHECKPOINT_FILE, ENCODER_FILE, Workspace

RECORD_FILE = "make-bundle.json"
DATA_DIR = "data.zarr"
BUNDLE_DIR = "bundle"
EDGE_LOGS_DIR = "record-logs"
LOSS_TAIL_STEPS = 10


class Stage(enum.Enum):
    """A training stage; its value names both its folder under OUT and its key in the record."""

    PRETRAIN = "pretrain"
    # A policy run with the pretraining's steps and batch size, for a method without
    # pretraining whose frame encoder the policy stage keeps frozen.
    WARMUP = "warmup"
    TRAIN = "train"

    def folder(self, out: Path) -> Path:
        """Where the stage's run writes under make-bundle's OUT."""
        return out / self.value

    @property
    def run_kind(self) -> str:
        """The `cordvip-train` command this stage runs."""
        return "pretrain" if self is Stage.PRETRAIN else "train"


@dataclass
class BundleOptions:
    """Everything a make-bundle run depends on; `to_dict` is what make-bundle.json records."""

    task: str
    demos: int
    out: Path
    first_seed: int = 0
    # More demonstrations of `record_demos`'s other kinds, on seeds from first_seed +
    # EXTRA_DEMO_SEED_OFFSETS[kind]; in-process recording only: each from a missed first grasp
    # on ("recovery"), each from a push of the arm off the expert's path on, on its way to the
    # toy ("pushed") or carrying it to the bowl ("carry-pushed"), each the carry of a toy held
    # off-centre by a grasp aimed off ("offset-hold").
    recovery_demos: int = 0
    pushed_demos: int = 0
    carry_pushed_demos: int = 0
    offset_hold_demos: int = 0
    # The expert's grasp in every demonstration (`cordvip-sim grasp-search`'s); None keeps the
    # task's own. In-process recording only.
    grasp: Grasp | None = None
    # Each frame's action: the measured state `action_lookahead_frames` on (the authors' rule
    # and 2), or the targets the expert commanded (expert.ACTION_SOURCES). Another lookahead
    # than the authors' needs in-process recording.
    action_source: str = "measured"
    action_lookahead_frames: int = ACTION_LOOKAHEAD_FRAMES
    record_via: str = "in-process"
    preset: str = "small"
    method: str = "cordvip"
    # Optimizer steps per stage; None keeps the preset's.
    pretrain_steps: int | None = None
    train_steps: int | None = None
    # cordvip-train's size and optimisation flags (MODEL_FLAGS, TRAIN_FLAGS but steps); None
    # keeps the preset's.
    sizes: dict[str, Any] = field(default_factory=dict)
    optimisation: dict[str, Any] = field(default_factory=dict)
    # Batch size of one stage; None keeps `optimisation`'s (else the preset's). A policy stage
    # on cached frame features can afford the authors' 256 where pretraining cannot.
    pretrain_batch_size: int | None = None
    train_batch_size: int | None = None
    # cordvip-train train --freeze-frame-encoder: the policy stage keeps the pretrained
    # PointNets and trains on their per-frame features. A method without pretraining gets a
    # warm-up policy stage of the pretraining's steps and batch size to train them instead,
    # so every method's PointNets see the same optimisation before they are frozen.
    freeze_frame_encoder: bool = False
    points: int | None = None
    static_object_points: int = DEFAULT_STATIC_OBJECT_POINTS
    hand_sampling_mode: str = "fps"
    scene_clouds: bool = False
    cordvip: Path | None = None
    # torch intra-op threads; None keeps torch's default (one per core). On a machine that
    # other work keeps busy, one thread can be faster than spinning OpenMP workers.
    threads: int | None = None
    progress: bool = True

    def extra_demos(self) -> dict[str, int]:
        """How many demonstrations of each kind besides the nominal ones (demos.DEMO_KINDS)."""
        return {
            "recovery": self.recovery_demos,
            "pushed": self.pushed_demos,
            "carry-pushed": self.carry_pushed_demos,
            "offset-hold": self.offset_hold_demos,
        }

    def to_dict(self) -> dict[str, Any]:
        values = dataclasses.asdict(self)
        values["out"] = str(self.out)
        values["grasp"] = None if self.grasp is None else self.grasp.as_json()
        values["cordvip"] = None if self.cordvip is None else str(self.cordvip)
        return values

    def namespace(self, data: Path, stage: Stage) -> argparse.Namespace:
        """The flags `cordvip-train pretrain|train` would have been given for this stage
        (a warm-up is a `train` run with the pretraining's steps and batch size)."""
        values: dict[str, Any] = dict.fromkeys((*MODEL_FLAGS, *TRAIN_FLAGS))
        values.update({k: v for k, v in self.sizes.items() if v is not None})
        values.update({k: v for k, v in self.optimisation.items() if v is not None})
        like_pretraining = stage is not Stage.TRAIN
        values["steps"] = self.pretrain_steps if like_pretraining else self.train_steps
        batch_size = self.pretrain_batch_size if like_pretraining else self.train_batch_size
        if batch_size is not None:
            values["batch_size"] = batch_size
        return argparse.Namespace(
            **values,
            data=data,
            preset=self.preset,
            method=self.method,
            points=self.points,
            freeze_encoder=False,
            freeze_frame_encoder=self.freeze_frame_encoder and stage is Stage.TRAIN,
            hand_sampling_mode=self.hand_sampling_mode,
        )

    def cloud_settings(self) -> CloudSettings:
        """The model's point counts (the preset's unless a flag says otherwise)."""
        model, _ = preset_configs(self.preset, "train")
        counts = {
            "hand_points": model.hand_points,
            "object_points": model.object_points,
            "scene_points": model.scene_points,
        }
        for name in counts:
            if self.points is not None:
                counts[name] = self.points
            if self.sizes.get(name) is not None:
                counts[name] = self.sizes[name]
        return CloudSettings(
            hand_points=counts["hand_points"],
            object_points=counts["object_points"],
            static_object_points=self.static_object_points,
            hand_sampling_mode=self.hand_sampling_mode,
            scene_points=counts["scene_points"] if self.needs_scene_clouds else 0,
        )

    @property
    def needs_scene_clouds(self) -> bool:
        return self.scene_clouds or self.method == "dp3"


def machine() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        names = [
            line.split(":", 1)[1].strip()
            for line in cpuinfo.read_text().splitlines()
            if line.startswith("model name")
        ]
        cpu = names[0] if names else cpu
    return {
        "cpu": cpu,
        "cpus": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "mujoco": mujoco.__version__,
        "cordvip": __version__,
    }


def shown_path(path: Path) -> str:
    """A path as the record shows it: relative to the repository when inside it, so the
    record names no folder of the machine that made it."""
    try:
        return str(path.resolve().relative_to(REPOSITORY_ROOT))
    except ValueError:
        return str(path)


def run_stage(
    options: BundleOptions, stage: Stage, data: Path, pretrained: Path | None
) -> dict[str, Any]:
    """Runs `stage` into its folder under `options.out`; returns its record."""
    config = run_config_from_args(options.namespace(data, stage), stage.run_kind)
    started = time.perf_counter()
    workspace = Workspace(config, data, stage.folder(options.out), pretrained)
    history = workspace.run(progress=options.progress)
    wall_s = time.perf_counter() - started
    tail = history.train[-LOSS_TAIL_STEPS:]
    return {
        "config": config.to_dict(),
        "steps": workspace.step,
        "first_loss": history.train[0],
        f"final_loss_mean_last_{LOSS_TAIL_STEPS}": sum(tail) / len(tail),
        "validation": [
            {"step": step, "loss": loss}
            for step, loss in zip(history.val_steps, history.val, strict=True)
        ],
        "train_windows": len(workspace.train_sampler),
        "validation_windows": len(workspace.val_sampler),
        "wall_s": round(wall_s, 1),
        "s_per_step": round(wall_s / max(1, workspace.step), 3),
    }


def make_bundle(options: BundleOptions, argv: list[str], log: Log = print) -> dict[str, Any]:
    """Runs every stage into `options.out`; returns what make-bundle.json holds."""
    out = options.out
    if out.exists() and any(out.iterdir()):
        raise DemoError(f"--out {out}: not empty; make-bundle writes a fresh folder")
    settings = options.cloud_settings()
    if options.task not in TASKS:
        raise DemoError(f"unknown task {options.task!r} (known: {', '.join(TASKS)})")
    settings.object_budgets(TASKS[options.task]())  # refuses a bad split before any work
    if options.record_via not in RECORD_VIA:
        raise DemoError(
            f"--record-via {options.record_via!r} is not one of {', '.join(RECORD_VIA)}"
        )
    for flag, count in options.extra_demos().items():
        if count < 0:
            raise DemoError(f"--{flag}-demos must not be negative, got {count}")
        if count and options.record_via != "in-process":
            raise DemoError(f"--{flag}-demos needs --record-via in-process")
    if options.action_lookahead_frames < 1:
        raise DemoError(
            f"--action-lookahead-frames must be at least 1, got {options.action_lookahead_frames}"
        )
    if (
        options.action_lookahead_frames != ACTION_LOOKAHEAD_FRAMES
        and options.record_via != "in-process"
    ):
        # The agent's recorder applies the authors' rule itself.
        raise DemoError("--action-lookahead-frames needs --record-via in-process")
    if options.action_source not in ACTION_SOURCES:
        raise DemoError(
            f"--action-source {options.action_source!r} is not one of {', '.join(ACTION_SOURCES)}"
        )
    if (
        options.action_source != "measured"
        and options.action_lookahead_frames != ACTION_LOOKAHEAD_FRAMES
    ):
        raise DemoError("--action-lookahead-frames needs --action-source measured")
    if options.grasp is not None and options.record_via != "in-process":
        raise DemoError("--grasp needs --record-via in-process")
    binary = find_cordvip_binary(options.cordvip)
    if options.threads is not None:
        torch.set_num_threads(options.threads)
    out.mkdir(parents=True, exist_ok=True)
    record: dict[str, Any] = {
        "command": shlex.join(["cordvip-sim", *argv]),
        "parameters": options.to_dict(),
        "cordvip_binary": shown_path(binary),
        "machine": machine(),
        "stages": {},
    }

    def save(status: str) -> None:
        record["status"] = status
        (out / RECORD_FILE).write_text(json.dumps(record, indent=2) + "\n")

    started = time.perf_counter()
    data = out / DATA_DIR
    extra = "".join(f" and {n} {kind} ones" for kind, n in options.extra_demos().items() if n)
    log(
        f"== record {options.demos} {options.task} demonstrations from seed {options.first_seed}"
        f" ({options.record_via}){extra}"
    )
    stage_started = time.perf_counter()

    def recorded(seeds: list[int], skipped_seeds: list[int], **extra: list[int]) -> None:
        record["stages"]["record"] = {
            "via": options.record_via,
            "seeds": seeds,
            "skipped_seeds": skipped_seeds,
            **extra,
            "wall_s": round(time.perf_counter() - stage_started, 1),
        }
        save("recorded")

    if options.record_via == "edge":
        # The agent writes the dataset, clouds included, as it records.
        summary = record_dataset_via_edge(
            data,
            options.task,
            options.demos,
            options.first_seed,
            binary,
            out / EDGE_LOGS_DIR,
            settings,
            log=log,
            action_source=options.action_source,
        )
        recorded(summary.seeds, summary.skipped_seeds)
    else:
        demos = record_demos(
            options.task, options.demos, options.first_seed, log=log, grasp=options.grasp
        )
        nominal_seeds = demos.seeds
        extra_seeds: dict[str, list[int]] = {}
        for kind, count in options.extra_demos().items():
            if not count:
                continue
            first_seed = options.first_seed + EXTRA_DEMO_SEED_OFFSETS[kind]
            more = record_demos(
                options.task, count, first_seed, log=log, kind=kind, grasp=options.grasp
            )
            key = kind.replace("-", "_")
            extra_seeds[f"{key}_seeds"] = more.seeds
            extra_seeds[f"{key}_skipped_seeds"] = more.skipped_seeds
            demos.episodes.extend(more.episodes)
        recorded(nominal_seeds, demos.skipped_seeds, **extra_seeds)
        log(f"== build {data} with the point-cloud service ({shown_path(binary)})")
        summary = build_dataset(
            data,
            demos,
            binary,
            settings,
            log=log,
            action_lookahead_frames=options.action_lookahead_frames,
            action_source=options.action_source,
        )
    record["stages"]["dataset"] = {**summary.to_dict(), "path": DATA_DIR}
    save("dataset built")

    pretrained = None
    model, _ = preset_configs(options.preset, "train")
    if dataclasses.replace(model, method=options.method).is_pretrained:
        log(f"== pretrain the encoder ({options.method}, preset {options.preset})")
        record["stages"][Stage.PRETRAIN.value] = run_stage(options, Stage.PRETRAIN, data, None)
        pretrained = Stage.PRETRAIN.folder(out) / ENCODER_FILE
        save("pretrained")
    elif options.freeze_frame_encoder:
        log(f"== warm up the encoder with the policy loss ({options.method} has no pretraining)")
        record["stages"][Stage.WARMUP.value] = run_stage(options, Stage.WARMUP, data, None)
        pretrained = Stage.WARMUP.folder(out) / ENCODER_FILE
        save("warmed up")

    log(f"== train the policy ({options.method})")
    record["stages"][Stage.TRAIN.value] = run_stage(options, Stage.TRAIN, data, pretrained)
    save("trained")

    log(f"== export {out / BUNDLE_DIR}")
    stage_started = time.perf_counter()
    parity = export_bundle(Stage.TRAIN.folder(out) / CHECKPOINT_FILE, out / BUNDLE_DIR)
    manifest = read_manifest(out / BUNDLE_DIR)
    record["stages"]["export"] = {
        "model_id": manifest["model_id"],
        "files_bytes": {
            path.name: path.stat().st_size for path in sorted((out / BUNDLE_DIR).iterdir())
        },
        "onnxruntime_vs_torch_max_abs_error": parity,
        "wall_s": round(time.perf_counter() - stage_started, 1),
    }
    budgets = ",".join(f"{k}={v}" for k, v in list(summary.object_points.items())[1:])
    record["serving"] = {
        "hand_sampling_mode": settings.hand_sampling_mode,
        "object_points": summary.object_points,
        "gateway_flags": f"--object-points {budgets}" if budgets else "",
    }
    record["total_wall_s"] = round(time.perf_counter() - started, 1)
    save("done")
    log(f"bundle {manifest['model_id']} in {out / BUNDLE_DIR} ({record['total_wall_s']:.0f} s)")
    return record
