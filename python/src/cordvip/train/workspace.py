"""One training run (pretraining or policy training): data, model, optimisation, checkpoints.

A run writes into its output folder:

    checkpoint.pt     resumable: model, EMA, optimizer, LR schedule, step, RNG states, config
    encoder.pt        the EMA encoder alone (and contact head), what `train --pretrained` loads:
                      a pretraining run's, or for a method without pretraining a policy
                      run's, whose frame encoder a longer run can then keep frozen
    loss_curve.png    training loss per step and validation loss per checkpoint
    losses.json       the same numbers

Batches are a pure function of (seed, epoch, step), and the diffusion noise comes from a
generator saved in the checkpoint, so a resumed run continues exactly as an uninterrupted one.
"""

from __future__ import annotations

import json
import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure
from torch import nn
from tqdm import tqdm

from cordvip.train.config import CORDVIP_METHODS, ModelConfig, RunConfig
from cordvip.train.dataset.sequence_sampler import SequenceSampler, episode_split
from cordvip.train.dataset.zarr_store import DatasetError, ZarrDataset, read_dataset
from cordvip.train.ema import ExponentialMovingAverage
from cordvip.train.policy import (
    FRAME_FEATURES,
    DiffusionPolicy,
    PretrainModel,
    encoder_payload,
    observation_keys,
)

CHECKPOINT_FORMAT = "cordvip-train-checkpoint"
ENCODER_FORMAT = "cordvip-pretrained-encoder"
CHECKPOINT_FILE = "checkpoint.pt"
ENCODER_FILE = "encoder.pt"
# Encoder sizes that must agree between a pretrained encoder and the policy that loads it.
ENCODER_FIELDS = (
    "pointnet_dim",
    "state_embed_dim",
    "attention_heads",
    "attention_ff_dim",
    "contact_head_hidden",
    "object_points",
    "n_obs_steps",
)
VAL_BATCHES = 4
FRAME_FEATURE_CHUNK = 256  # dataset frames per forward pass when caching frame features


def seed_everything(seed: int) -> None:
    random.seed(seed)
    torch.manual_seed(seed)
    np.random.seed(seed)  # noqa: NPY002  (third-party code may draw from numpy's global RNG)


def cosine_with_warmup(warmup_steps: int, total_steps: int) -> Callable[[int], float]:
    """LR factor per optimizer step: linear warm-up from 0, then half a cosine to 0."""

    def factor(step: int) -> float:
        if step < warmup_steps:
            return step / max(1, warmup_steps)
        progress = (step - warmup_steps) / max(1, total_steps - warmup_steps)
        return max(0.0, 0.5 * (1.0 + math.cos(math.pi * progress)))

    return factor


def dataset_keys(config: RunConfig) -> list[str]:
    keys = observation_keys(config.model)
    if config.stage == "train":
        keys.append("joint_action")
    elif config.model.has_contact_head:
        keys.append("contact_map")
    return keys


def load_run_dataset(config: RunConfig, data_path: str | Path) -> ZarrDataset:
    model = config.model
    points = {
        "hand_point_cloud": model.hand_points,
        "object_point_cloud": model.object_points,
        "scene_point_cloud": model.scene_points,
    }
    return read_dataset(data_path, dataset_keys(config), points)


@dataclass
class LossHistory:
    train: list[float] = field(default_factory=list)
    val_steps: list[int] = field(default_factory=list)
    val: list[float] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"train": self.train, "val_steps": self.val_steps, "val": self.val}


class Workspace:
    def __init__(
        self,
        config: RunConfig,
        data_path: str | Path,
        out_dir: str | Path,
        pretrained_encoder: str | Path | None = None,
        resume: bool = False,
    ) -> None:
        """`resume` continues from `out_dir/checkpoint.pt` (whose weights replace any
        pretrained encoder, so none is needed)."""
        self.config = config
        self.out_dir = Path(out_dir)
        self.device = resolve_device(config.train.device)
        train = config.train
        seed_everything(train.seed)

        self.dataset = load_run_dataset(config, data_path)
        if config.stage == "pretrain" and config.model.method not in CORDVIP_METHODS:
            raise ValueError(f"method {config.model.method} has no pretraining stage")
        n_obs = config.model.n_obs_steps
        val_mask = episode_split(self.dataset.n_episodes, train.val_ratio, train.split_seed)
        bounds = self.dataset.episode_bounds()
        pad_after = config.model.n_action_steps - 1

        def sampler(mask: np.ndarray) -> SequenceSampler:
            return SequenceSampler(bounds, config.model.horizon, n_obs - 1, pad_after, mask)

        self.train_sampler = sampler(~val_mask)
        self.val_sampler = sampler(val_mask)
        if len(self.train_sampler) == 0:
            raise DatasetError(f"{data_path}: no training window fits the episodes")
        self.model: nn.Module = (
            PretrainModel(config.model)
            if config.stage == "pretrain"
            else DiffusionPolicy(config.model)
        )
        self.model.normalizer.fit(self.dataset.arrays)
        # What batches are gathered from: the dataset, or with a frozen frame encoder its
        # cached features in place of the frame sources.
        self.arrays = self.dataset.arrays
        if config.stage == "train":
            self._prepare_encoder(pretrained_encoder, load=not resume)
        self.model.to(self.device)
        trainable = [p for p in self.model.parameters() if p.requires_grad]
        self.optimizer = torch.optim.AdamW(
            trainable,
            lr=train.lr,
            betas=train.betas,
            eps=train.eps,
            weight_decay=train.weight_decay,
        )
        self.lr_scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, cosine_with_warmup(train.warmup_steps, train.steps)
        )
        self.ema = ExponentialMovingAverage(
            self.model, train.ema_power, train.ema_inv_gamma, train.ema_max_decay
        )
        self.noise_generator = torch.Generator().manual_seed(train.seed)
        self.step = 0
        self.history = LossHistory()
        if resume:
            self.load_checkpoint(self.out_dir / CHECKPOINT_FILE)
        if config.stage == "train" and (train.freeze_encoder or train.freeze_frame_encoder):
            self.arrays = self._with_cached_frame_features(self.model)
        # Observations are read for the first n_obs frames of a window only.
        self.first_k = {k: n_obs for k in self.arrays if k != "joint_action"}

    def _prepare_encoder(self, pretrained_encoder: str | Path | None, load: bool) -> None:
        model_config = self.config.model
        policy: DiffusionPolicy = self.model
        if load and model_config.is_pretrained and pretrained_encoder is None:
            raise ValueError(
                f"method {model_config.method} fine-tunes a pretrained encoder: pass"
                " --pretrained RUN/encoder.pt (or use method cordvip_no_pretrain)"
            )
        if load and pretrained_encoder is not None:
            # A pretraining run's encoder, or for a method without pretraining the encoder a
            # policy run of it trained.
            policy.load_pretrained_encoder(load_encoder_payload(pretrained_encoder, model_config))
        train = self.config.train
        if train.freeze_frame_encoder and load and pretrained_encoder is None:
            raise ValueError(
                "--freeze-frame-encoder keeps a trained frame encoder, but method"
                f" {model_config.method} has no pretraining: pass --pretrained RUN/encoder.pt"
                " of a short policy run of it"
            )
        if train.freeze_encoder:
            policy.obs_encoder.requires_grad_(False)
        if train.freeze_encoder or train.freeze_frame_encoder:
            for parameter in policy.obs_encoder.frame_encoder_parameters():
                parameter.requires_grad_(False)

    def _with_cached_frame_features(self, policy: DiffusionPolicy) -> dict[str, np.ndarray]:
        """The dataset with each frame's features in place of its frame sources.

        Exact, not an approximation: the frame encoder has no dropout or batch norm, so a
        frozen one gives every frame the same features in every window and step.
        """
        sources = policy.obs_encoder.frame_sources
        arrays = self.dataset.arrays
        n_frames = len(arrays["joint_state"])
        chunks = []
        for start in range(0, n_frames, FRAME_FEATURE_CHUNK):
            frames = slice(start, start + FRAME_FEATURE_CHUNK)
            chunk = {k: torch.from_numpy(arrays[k][frames]).to(self.device) for k in sources}
            chunks.append(policy.encode_frames(chunk).cpu())
        cached = {k: v for k, v in arrays.items() if k not in sources}
        cached[FRAME_FEATURES] = torch.cat(chunks).numpy()
        return cached

    # ---- optimisation -------------------------------------------------------------------

    def batch(self, sampler: SequenceSampler, window_ids: np.ndarray) -> dict[str, torch.Tensor]:
        arrays = sampler.sample(self.arrays, window_ids, self.first_k)
        return {k: torch.from_numpy(v).to(self.device) for k, v in arrays.items()}

    def window_ids(self, step: int) -> np.ndarray:
        """Windows of optimizer step `step`: epoch-wise permutations seeded by (seed, epoch)."""
        n_windows = len(self.train_sampler)
        batch_size = min(self.config.train.batch_size, n_windows)
        per_epoch = math.ceil(n_windows / batch_size)
        epoch, index = divmod(step, per_epoch)
        order = np.random.default_rng([self.config.train.seed, epoch]).permutation(n_windows)
        return order[index * batch_size : (index + 1) * batch_size]

    def loss(self, model: nn.Module, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        if isinstance(model, PretrainModel):
            return sum(model.compute_losses(batch).values())
        return model.compute_loss(batch, self.noise_generator)

    def run(self, until_step: int | None = None, progress: bool = True) -> LossHistory:
        """Train to `config.train.steps` (or stop early at `until_step`, as an interruption
        would), checkpointing every `checkpoint_every` steps and at the end."""
        train = self.config.train
        end = train.steps if until_step is None else min(until_step, train.steps)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.model.train()
        bar = tqdm(
            total=end,
            initial=self.step,
            desc=self.config.stage,
            disable=not progress,
            dynamic_ncols=True,
        )
        while self.step < end:
            batch = self.batch(self.train_sampler, self.window_ids(self.step))
            loss = self.loss(self.model, batch)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            self.lr_scheduler.step()
            self.ema.update(self.model)
            self.step += 1
            self.history.train.append(float(loss.detach()))
            bar.update(1)
            bar.set_postfix(loss=f"{self.history.train[-1]:.4f}")
            if self.step % train.checkpoint_every == 0 or self.step == end:
                self._record_validation()
                self.save_checkpoint()
        bar.close()
        if self.step == train.steps:
            self.save_encoder()
        return self.history

    @torch.no_grad()
    def _record_validation(self) -> None:
        if len(self.val_sampler) == 0:
            return
        # A generator of its own, so validation does not shift the training noise stream.
        generator_state = self.noise_generator.get_state()
        self.noise_generator.manual_seed(self.config.train.seed + 1)
        batch_size = self.config.train.batch_size
        ids = np.arange(len(self.val_sampler))[: VAL_BATCHES * batch_size]
        losses = [
            float(self.loss(self.ema.averaged, self.batch(self.val_sampler, chunk)))
            for chunk in np.array_split(ids, math.ceil(len(ids) / batch_size))
        ]
        self.noise_generator.set_state(generator_state)
        self.history.val_steps.append(self.step)
        self.history.val.append(float(np.mean(losses)))

    # ---- artefacts ----------------------------------------------------------------------

    def save_checkpoint(self) -> Path:
        payload = {
            "format": CHECKPOINT_FORMAT,
            "config": self.config.to_dict(),
            "step": self.step,
            "model": self.model.state_dict(),
            "ema": self.ema.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "lr_scheduler": self.lr_scheduler.state_dict(),
            "rng": {
                "noise_generator": self.noise_generator.get_state(),
                "torch": torch.get_rng_state(),
                "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
            },
            "history": self.history.to_dict(),
        }
        path = self.out_dir / CHECKPOINT_FILE
        atomic_torch_save(payload, path)
        (self.out_dir / "losses.json").write_text(json.dumps(self.history.to_dict()))
        plot_losses(self.history, self.out_dir / "loss_curve.png", self.config.stage)
        return path

    def load_checkpoint(self, path: str | Path) -> None:
        payload = load_checkpoint_payload(path)
        # Through RunConfig, so a checkpoint from before a field existed reads with its default.
        saved = RunConfig.from_dict(payload["config"]).to_dict()
        if _without_device(saved) != _without_device(self.config.to_dict()):
            raise ValueError(f"{path}: the checkpoint was written by a run with another config")
        self.model.load_state_dict(payload["model"])
        self.ema.load_state_dict(payload["ema"])
        self.optimizer.load_state_dict(payload["optimizer"])
        self.lr_scheduler.load_state_dict(payload["lr_scheduler"])
        self.step = int(payload["step"])
        rng = payload["rng"]
        self.noise_generator.set_state(rng["noise_generator"])
        torch.set_rng_state(rng["torch"])
        if rng["cuda"] and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(rng["cuda"])
        history = payload["history"]
        self.history = LossHistory(history["train"], history["val_steps"], history["val"])

    def save_encoder(self) -> Path:
        payload = {
            "format": ENCODER_FORMAT,
            "config": self.config.to_dict(),
            **encoder_payload(self.ema.averaged),
        }
        path = self.out_dir / ENCODER_FILE
        atomic_torch_save(payload, path)
        return path


def _without_device(config: dict) -> dict:
    # A run may resume on another device; everything else must match.
    return {**config, "train": {**config["train"], "device": None}}


def resolve_device(name: str) -> torch.device:
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"--device {name}: CUDA is not available on this machine")
    return torch.device(name)


def atomic_torch_save(payload: dict, path: Path) -> None:
    """Write then rename, so an interrupted save never leaves a truncated checkpoint."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def load_checkpoint_payload(path: str | Path) -> dict:
    payload = torch.load(path, map_location="cpu", weights_only=True)
    if payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a cordvip-train checkpoint")
    return payload


def load_encoder_payload(path: str | Path, expected: ModelConfig) -> dict:
    """A pretrained encoder file, checked against the policy's sizes and method."""
    payload = torch.load(path, map_location="cpu", weights_only=True)
    if payload.get("format") != ENCODER_FORMAT:
        raise ValueError(f"{path}: not an encoder written by a `cordvip-train` run")
    pretrained = payload["config"]["model"]
    wanted = expected.to_dict()
    if pretrained["method"] != wanted["method"]:
        raise ValueError(
            f"{path}: trained with method {pretrained['method']}, this run is {wanted['method']}"
        )
    mismatched = [f for f in ENCODER_FIELDS if pretrained[f] != wanted[f]]
    if mismatched:
        details = ", ".join(f"{f}: {pretrained[f]} vs {wanted[f]}" for f in mismatched)
        raise ValueError(f"{path}: encoder sizes differ from this run ({details})")
    return payload


def plot_losses(history: LossHistory, path: Path, title: str) -> None:
    # A bare Figure renders with the Agg backend and touches no pyplot global state.
    figure = Figure(figsize=(7, 4))
    axes = figure.subplots()
    steps = np.arange(1, len(history.train) + 1)
    axes.plot(steps, history.train, lw=0.6, alpha=0.5, label="train (per step)")
    if len(history.train) >= 20:
        window = max(10, len(history.train) // 50)
        smoothed = np.convolve(history.train, np.ones(window) / window, mode="valid")
        axes.plot(steps[window - 1 :], smoothed, lw=1.5, label=f"train ({window}-step mean)")
    if history.val:
        axes.plot(history.val_steps, history.val, "o-", label="validation (EMA)")
    axes.set_xlabel("optimizer step")
    axes.set_ylabel("loss")
    axes.set_yscale("log")
    axes.set_title(title)
    axes.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=100)
