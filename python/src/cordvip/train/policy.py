"""The diffusion policy and the pretraining model, both around one observation encoder.

Timing (To = n_obs_steps, Ta = n_action_steps, horizon = 12)::

    frame:      0   1   2   3   4   5   6   7   8   9  10  11
    obs:        |---- To ----|
    trajectory: |------------------ horizon ------------------|
    executed:               |------------- Ta -------------|     from To - 1
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from cordvip.train.config import HAND_JOINTS, JOINT_DIM, OBJECT_POSE_DIM, ModelConfig
from cordvip.train.dataset.normalizer import LinearNormalizer
from cordvip.train.model.conditional_unet1d import ConditionalUnet1D
from cordvip.train.model.observation_encoder import (
    ContactHead,
    CoordinationHeads,
    CordvipEncoder,
    build_encoder,
)
from cordvip.train.noise_scheduler import SCHEDULER_SETTINGS, make_ddim_scheduler

# Batch key of precomputed per-frame features (B, n_obs, frame_feature_dim), which stand in
# for the frame sources when the frame encoder is frozen (Workspace caches them).
FRAME_FEATURES = "frame_features"


def normalizer_channels(config: ModelConfig) -> dict[str, int]:
    """Normalizer keys of a method: its frame sources, joint_state and joint_action."""
    channels = {"joint_state": JOINT_DIM, "joint_action": JOINT_DIM}
    if config.method == "dp3":
        channels["scene_point_cloud"] = 3
    elif config.method == "state_dp":
        channels["object_pose"] = OBJECT_POSE_DIM
    else:
        channels["hand_point_cloud"] = 3
        channels["object_point_cloud"] = 3
    return channels


def observation_keys(config: ModelConfig) -> list[str]:
    return [k for k in normalizer_channels(config) if k != "joint_action"]


class DiffusionPolicy(nn.Module):
    """Encoder + conditional U-Net + DDIM; x0-prediction on the normalized 12x22 trajectory."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.normalizer = LinearNormalizer(normalizer_channels(config))
        self.obs_encoder = build_encoder(config)
        # Kept from pretraining only to report predicted contact maps in the bundle; no loss
        # reaches it during policy training, so it stays frozen.
        self.contact_head = ContactHead(config) if config.has_contact_head else None
        if self.contact_head is not None:
            self.contact_head.requires_grad_(False)
        self.model = ConditionalUnet1D(
            action_dim=JOINT_DIM,
            global_cond_dim=self.obs_encoder.condition_dim,
            down_dims=config.unet_down_dims,
            kernel_size=config.unet_kernel_size,
            groups=config.unet_groups,
            step_embed_dim=config.diffusion_step_embed_dim,
        )
        self.noise_scheduler = make_ddim_scheduler()

    def condition(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        if FRAME_FEATURES in obs:
            joint_state = self.normalizer["joint_state"].normalize(obs["joint_state"])
            return self.obs_encoder.fuse_window(obs[FRAME_FEATURES], joint_state)
        nobs = self.normalizer.normalize({k: obs[k] for k in observation_keys(self.config)})
        return self.obs_encoder(nobs)

    @torch.no_grad()
    def encode_frames(self, frames: dict[str, torch.Tensor]) -> torch.Tensor:
        """Raw frame sources, each (N, ...) -> (N, frame_feature_dim) features."""
        sources = self.obs_encoder.frame_sources
        normalized = self.normalizer.normalize({k: frames[k] for k in sources})
        return self.obs_encoder.encode_frames(*(normalized[k] for k in sources))

    def compute_loss(
        self, batch: dict[str, torch.Tensor], generator: torch.Generator
    ) -> torch.Tensor:
        condition = self.condition(batch)
        trajectory = self.normalizer["joint_action"].normalize(batch["joint_action"])
        # Noise and timesteps come from a CPU generator so runs are reproducible and resumable
        # on any device.
        noise = torch.randn(trajectory.shape, generator=generator).to(trajectory.device)
        timesteps = torch.randint(
            0,
            SCHEDULER_SETTINGS["num_train_timesteps"],
            (trajectory.shape[0],),
            generator=generator,
        ).to(trajectory.device)
        noisy = self.noise_scheduler.add_noise(trajectory, noise, timesteps)
        prediction = self.model(noisy, timesteps, condition)
        # prediction_type "sample": the target is the clean trajectory; no inpainting mask.
        return F.mse_loss(prediction, trajectory)

    @torch.no_grad()
    def predict_action(
        self, obs: dict[str, torch.Tensor], initial_noise: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Raw observation window -> raw (unnormalized) actions.

        Returns `action_pred` (B, horizon, 22) and `action` (B, n_action_steps, 22), the slice
        [n_obs - 1, n_obs - 1 + n_action_steps) that the authors execute.
        """
        condition = self.condition(obs)
        scheduler = make_ddim_scheduler()
        scheduler.set_timesteps(SCHEDULER_SETTINGS["num_inference_steps"])
        trajectory = initial_noise.to(condition.device)
        for t in scheduler.timesteps:
            timestep = t.to(condition.device).expand(trajectory.shape[0])
            model_output = self.model(trajectory, timestep, condition)
            trajectory = scheduler.step(
                model_output, t, trajectory, eta=SCHEDULER_SETTINGS["eta"]
            ).prev_sample
        action_pred = self.normalizer["joint_action"].unnormalize(trajectory)
        start = self.config.n_obs_steps - 1
        return {
            "action_pred": action_pred,
            "action": action_pred[:, start : start + self.config.n_action_steps],
        }

    def load_pretrained_encoder(self, payload: dict) -> None:
        """Load a run's `encoder_payload` (encoder, and the contact head if any)."""
        self.obs_encoder.load_state_dict(payload["obs_encoder_state_dict"])
        if self.contact_head is not None:
            if "contact_head_state_dict" not in payload:
                raise ValueError(
                    f"method {self.config.method} keeps a contact head, but the pretrained"
                    " encoder file has none (pretrained with a method without contact loss?)"
                )
            self.contact_head.load_state_dict(payload["contact_head_state_dict"])


class PretrainModel(nn.Module):
    """Encoder + contact and/or coordination heads; L = L_arm + L_hand + L_contact."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if not config.is_pretrained:
            raise ValueError(f"method {config.method} has no pretraining stage")
        self.config = config
        # Pretraining reads observations only, so it normalizes no actions.
        channels = normalizer_channels(config)
        self.normalizer = LinearNormalizer({k: channels[k] for k in observation_keys(config)})
        self.obs_encoder = CordvipEncoder(config)
        self.contact_head = ContactHead(config) if config.has_contact_head else None
        self.coordination_heads = (
            CoordinationHeads(config) if config.has_coordination_heads else None
        )

    def compute_losses(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        keys = observation_keys(self.config)
        nobs = self.normalizer.normalize({k: batch[k] for k in keys})
        encoder = self.obs_encoder
        streams = encoder.streams(encoder.window_features(nobs), nobs["joint_state"])
        losses: dict[str, torch.Tensor] = {}
        if self.contact_head is not None:
            # Raw contact maps of the obs frames (the authors do not normalize them).
            losses["contact"] = F.mse_loss(self.contact_head(streams), batch["contact_map"])
        if self.coordination_heads is not None:
            arm, hand = self.coordination_heads(streams)
            last_state = nobs["joint_state"][:, -1]  # t = n_obs - 1
            losses["arm"] = F.mse_loss(arm, last_state[:, HAND_JOINTS:])
            losses["hand"] = F.mse_loss(hand, last_state[:, :HAND_JOINTS])
        return losses


def encoder_payload(model: DiffusionPolicy | PretrainModel) -> dict:
    """What `train --pretrained` loads from a run: its encoder and contact head, if any.

    A pretraining run's coordination heads are dropped like the authors'; a policy run's
    U-Net too, so a method without pretraining can start a run from the encoder a short
    policy run trained (make-bundle's warm-up).
    """
    payload = {"obs_encoder_state_dict": model.obs_encoder.state_dict()}
    if model.contact_head is not None:
        payload["contact_head_state_dict"] = model.contact_head.state_dict()
    return payload
