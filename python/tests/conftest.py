"""Shared fixtures: a tiny synthetic dataset and tiny runs trained on it once per session."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import pytest

from cordvip.train.config import RunConfig, preset_configs
from cordvip.train.dataset.synthetic import write_synthetic_dataset
from cordvip.train.workspace import Workspace

POINTS = 128


def make_tiny_config(stage: str, method: str = "cordvip", **train_overrides: object) -> RunConfig:
    """The small preset shrunk further so a step takes ~0.1 s on two cores."""
    model, train = preset_configs("small", stage)
    model = dataclasses.replace(
        model,
        method=method,
        hand_points=POINTS,
        object_points=POINTS,
        scene_points=POINTS,
        pointnet_dim=64,
        attention_ff_dim=128,
        contact_head_hidden=(128,),
        coordination_head_hidden=(64,),
        unet_down_dims=(32, 64, 128),
    )
    settings = {
        "steps": 24,
        "batch_size": 16,
        "warmup_steps": 2,
        "lr": 1e-3,
        "checkpoint_every": 12,
    }
    settings.update(train_overrides)
    train = dataclasses.replace(train, **settings)
    return RunConfig(stage=stage, preset="custom", model=model, train=train)


@pytest.fixture(scope="session")
def tiny_config() -> Callable[..., RunConfig]:
    """make_tiny_config, for tests that build runs of their own."""
    return make_tiny_config


@pytest.fixture(scope="session")
def dataset_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("data") / "synthetic.zarr"
    return write_synthetic_dataset(path, n_episodes=3, frames_per_episode=30, points=POINTS)


@pytest.fixture(scope="session")
def pretrain_run(dataset_path: Path, tmp_path_factory: pytest.TempPathFactory) -> Workspace:
    out = tmp_path_factory.mktemp("pre")
    workspace = Workspace(make_tiny_config("pretrain"), dataset_path, out)
    workspace.run(progress=False)
    return workspace


@pytest.fixture(scope="session")
def policy_run(
    dataset_path: Path, pretrain_run: Workspace, tmp_path_factory: pytest.TempPathFactory
) -> Workspace:
    encoder = pretrain_run.out_dir / "encoder.pt"
    out = tmp_path_factory.mktemp("policy")
    workspace = Workspace(make_tiny_config("train"), dataset_path, out, pretrained_encoder=encoder)
    workspace.run(progress=False)
    return workspace
