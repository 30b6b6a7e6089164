"""Run configuration: methods, presets and every size, as JSON-able dataclasses.

A configuration is stored in checkpoints and bundles as a plain dict (``to_dict``), never as a
pickled object, so a checkpoint can be read without this package's classes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

Method = Literal[
    "cordvip",
    "cordvip_no_contact",
    "cordvip_no_coordination",
    "cordvip_no_pretrain",
    "dp3",
    "state_dp",
]
METHODS: tuple[str, ...] = (
    "cordvip",
    "cordvip_no_contact",
    "cordvip_no_coordination",
    "cordvip_no_pretrain",
    "dp3",
    "state_dp",
)
CORDVIP_METHODS = frozenset(m for m in METHODS if m.startswith("cordvip"))
PRESETS: tuple[str, ...] = ("paper", "small")

# The project's 22-joint contract order (proto/cordvip/v1/types.proto, JointIndex).
JOINT_NAMES: tuple[str, ...] = (
    *(f"leap_{i}" for i in range(16)),
    "shoulder_pan",
    "shoulder_lift",
    "elbow",
    "wrist_1",
    "wrist_2",
    "wrist_3",
)
HAND_JOINTS = 16  # joint_state[:16] is the LEAP hand, joint_state[16:] the UR5 arm
ARM_JOINTS = 6
JOINT_DIM = HAND_JOINTS + ARM_JOINTS
OBJECT_POSE_DIM = 7  # x, y, z, qw, qx, qy, qz of the first tracked object, base frame


@dataclass
class ModelConfig:
    """Network sizes. Defaults are the authors' (`paper` preset)."""

    method: str = "cordvip"
    # Points per cloud the graphs are built for (the serving side must send exactly this many).
    hand_points: int = 1024
    object_points: int = 1024
    scene_points: int = 1024
    # PointNet global feature per cloud (authors: encoder_output_dim = 1024).
    pointnet_dim: int = 1024
    # Hand/arm joint projections before their cross-attention (authors: 64).
    state_embed_dim: int = 64
    attention_heads: int = 4
    attention_ff_dim: int = 1024
    # DP3 baseline: state MLP widths (DP3's state_mlp_size).
    dp3_state_mlp: tuple[int, ...] = (64, 64)
    # Pretraining heads (create_fc stacks: Linear+ReLU, plain last Linear).
    contact_head_hidden: tuple[int, ...] = (2048, 1024, 1024)
    coordination_head_hidden: tuple[int, ...] = (512, 256, 64)
    # Conditional U-Net (DP/DP3 ConditionalUnet1D).
    unet_down_dims: tuple[int, ...] = (512, 1024, 2048)
    unet_kernel_size: int = 5
    unet_groups: int = 8
    diffusion_step_embed_dim: int = 64
    # Sequence timing (To, Ta, horizon) in control steps.
    horizon: int = 12
    n_obs_steps: int = 4
    n_action_steps: int = 8

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method {self.method!r} is not one of {', '.join(METHODS)}")
        # Two stride-2 downsamplings then two upsamplings: 12 -> 6 -> 3 -> 6 -> 12.
        downsamplings = len(self.unet_down_dims) - 1
        if self.horizon % (2**downsamplings) != 0:
            raise ValueError(
                f"horizon {self.horizon} must be divisible by {2**downsamplings} "
                f"for {len(self.unet_down_dims)} U-Net levels"
            )
        if self.n_obs_steps - 1 + self.n_action_steps > self.horizon:
            raise ValueError(
                f"n_obs_steps - 1 + n_action_steps = {self.n_obs_steps - 1 + self.n_action_steps}"
                f" exceeds horizon {self.horizon}"
            )
        if self.pointnet_dim % self.attention_heads or self.state_embed_dim % self.attention_heads:
            raise ValueError(
                "pointnet_dim and state_embed_dim must be divisible by attention_heads"
            )

    @property
    def has_contact_head(self) -> bool:
        """Methods pretrained with the contact loss keep its head (the bundle's `contact`)."""
        return self.method in ("cordvip", "cordvip_no_coordination")

    @property
    def has_coordination_heads(self) -> bool:
        return self.method in ("cordvip", "cordvip_no_contact")

    @property
    def is_pretrained(self) -> bool:
        return self.has_contact_head or self.has_coordination_heads

    def to_dict(self) -> dict[str, Any]:
        return _jsonable(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ModelConfig:
        return cls(**_tuplify(cls, values))


@dataclass
class TrainConfig:
    """Optimisation settings. Defaults are the authors' (`paper` preset)."""

    steps: int = 1000
    batch_size: int = 256
    lr: float = 1e-4
    betas: tuple[float, float] = (0.95, 0.999)
    eps: float = 1e-8
    weight_decay: float = 1e-6
    warmup_steps: int = 500
    ema_power: float = 0.75
    ema_inv_gamma: float = 1.0
    ema_max_decay: float = 0.9999
    # Train the U-Net only: the whole observation encoder keeps its loaded weights.
    freeze_encoder: bool = False
    # Keep the per-frame encoder (the PointNets: the bundle's frame_encoder graph) as loaded
    # and train window fusion + U-Net. Its features are then computed once per dataset frame
    # instead of once per window position and step, which on a 2-core CPU makes a window
    # tens of times cheaper to train on (BENCHMARKS.md); the authors fine-tune the whole
    # encoder (freeze_encoder false).
    freeze_frame_encoder: bool = False
    val_ratio: float = 0.02
    split_seed: int = 0
    seed: int = 42
    checkpoint_every: int = 500
    device: str = "cpu"

    def to_dict(self) -> dict[str, Any]:
        return _jsonable(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        return cls(**_tuplify(cls, values))


@dataclass
class RunConfig:
    """Everything one run needs; the `config` entry of every checkpoint."""

    stage: Literal["pretrain", "train"]
    preset: str
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    hand_sampling_mode: str = "fps"
    # The box the dataset's scene clouds were cropped to (zarr_store.SCENE_CROP_ATTR); None:
    # the paper's box.
    scene_crop: dict[str, list[float]] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "stage": self.stage,
            "preset": self.preset,
            "model": self.model.to_dict(),
            "train": self.train.to_dict(),
            "hand_sampling_mode": self.hand_sampling_mode,
            "scene_crop": self.scene_crop,
        }

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> RunConfig:
        return cls(
            stage=values["stage"],
            preset=values["preset"],
            model=ModelConfig.from_dict(values["model"]),
            train=TrainConfig.from_dict(values["train"]),
            hand_sampling_mode=values["hand_sampling_mode"],
            # A checkpoint from before the crop was recorded reads as the paper's box, which
            # is wrong for the simulated cell's datasets of that time: retrain those.
            scene_crop=values.get("scene_crop"),
        )


def preset_configs(preset: str, stage: str) -> tuple[ModelConfig, TrainConfig]:
    """The sizes of a named preset; callers override single fields from flags."""
    if preset not in PRESETS:
        raise ValueError(f"preset {preset!r} is not one of {', '.join(PRESETS)}")
    # Pretraining uses horizon 12, n_obs 4, n_action 6 (authors' CordViP_pretrain.yaml).
    n_action_steps = 6 if stage == "pretrain" else 8
    if preset == "paper":
        return ModelConfig(n_action_steps=n_action_steps), TrainConfig()
    # `small`: 4x narrower PointNet, U-Net 128/256/512 (~34 M parameters) and 512 points per
    # cloud (a prefix of the FPS order, see read_dataset), so that 1000 steps of batch 32 take
    # ~20 min on a 2-core CPU (~1.2 s/step; 1024 points would be ~3 s/step).
    model = ModelConfig(
        hand_points=512,
        object_points=512,
        scene_points=512,
        pointnet_dim=256,
        contact_head_hidden=(1024, 512, 512),
        unet_down_dims=(128, 256, 512),
        n_action_steps=n_action_steps,
    )
    train = TrainConfig(steps=1000, batch_size=32, warmup_steps=50, checkpoint_every=250)
    return model, train


def _jsonable(values: dict[str, Any]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}


def _tuplify(cls: type, values: dict[str, Any]) -> dict[str, Any]:
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = set(values) - known
    if unknown:
        raise ValueError(f"unknown {cls.__name__} keys: {', '.join(sorted(unknown))}")
    return {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
