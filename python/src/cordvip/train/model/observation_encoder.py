"""Observation encoders, split the way the bundle is: per-frame features, then window fusion.

Every encoder maps a window of normalized observations (B, T=n_obs, ...) to one flat condition
vector for the U-Net. `encode_frames` sees one frame at a time, so the serving side can encode a
frame once and reuse its features in the next n_obs - 1 windows; `fuse_window` sees the whole
window of frame features and joint states.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from cordvip.train.config import HAND_JOINTS, JOINT_DIM, OBJECT_POSE_DIM, ModelConfig
from cordvip.train.model.cross_attention import CrossTransformer
from cordvip.train.model.mlp import mlp
from cordvip.train.model.pointnet import PointNet


class CordvipStreams(NamedTuple):
    """The encoder's four per-frame outputs, each (B, T, dim)."""

    robot: torch.Tensor  # hand-cloud feature after attending to the object
    object: torch.Tensor  # object-cloud feature after attending to the hand
    hand: torch.Tensor  # hand-joint embedding after attending to the arm
    arm: torch.Tensor  # arm-joint embedding after attending to the hand

    def condition(self) -> torch.Tensor:
        """(B, T * per-frame width), time-major: the authors' global_cond."""
        per_frame = torch.cat([self.robot, self.object, self.hand, self.arm], dim=-1)
        return per_frame.flatten(start_dim=1)


class ObservationEncoder(nn.Module):
    """Interface shared by the CordViP encoder and the baselines' encoders."""

    # Dataset keys of the per-frame inputs, in frame_encoder graph order.
    frame_sources: tuple[str, ...]
    # Attributes holding every parameter that encode_frames uses.
    frame_modules: tuple[str, ...] = ()
    frame_feature_dim: int
    condition_dim: int

    def encode_frames(self, *frame_inputs: torch.Tensor) -> torch.Tensor:
        """One (B', ...) tensor per frame source -> (B', frame_feature_dim)."""
        raise NotImplementedError

    def fuse_window(self, frame_features: torch.Tensor, joint_states: torch.Tensor) -> torch.Tensor:
        """(B, T, frame_feature_dim), (B, T, 22) -> (B, condition_dim)."""
        raise NotImplementedError

    def frame_encoder_parameters(self) -> list[nn.Parameter]:
        return [p for name in self.frame_modules for p in getattr(self, name).parameters()]

    def window_features(self, nobs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Frame features of a whole normalized observation window, (B, T, F)."""
        first = nobs[self.frame_sources[0]]
        B, T = first.shape[:2]
        per_frame = [nobs[k].flatten(0, 1) for k in self.frame_sources]
        return self.encode_frames(*per_frame).view(B, T, -1)

    def forward(self, nobs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.fuse_window(self.window_features(nobs), nobs["joint_state"])


class CordvipEncoder(ObservationEncoder):
    """The authors' PointROEncoder: two PointNets, robot/object and hand/arm cross-attention."""

    frame_sources = ("hand_point_cloud", "object_point_cloud")
    frame_modules = ("encoder_robot", "encoder_object")

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        dim, embed = config.pointnet_dim, config.state_embed_dim
        heads, ff = config.attention_heads, config.attention_ff_dim
        self.pointnet_dim = dim
        self.encoder_robot = PointNet(dim)
        self.encoder_object = PointNet(dim)
        self.attention_robot = CrossTransformer(dim, heads, ff)
        self.attention_object = CrossTransformer(dim, heads, ff)
        self.hand_projection = nn.Linear(HAND_JOINTS, embed)
        self.arm_projection = nn.Linear(JOINT_DIM - HAND_JOINTS, embed)
        self.attention_hand = CrossTransformer(embed, heads, ff)
        self.attention_arm = CrossTransformer(embed, heads, ff)
        self.frame_feature_dim = 2 * dim
        self.condition_dim = config.n_obs_steps * (2 * dim + 2 * embed)

    def encode_frames(self, *frame_inputs: torch.Tensor) -> torch.Tensor:
        hand_points, object_points = frame_inputs
        return torch.cat([self.encoder_robot(hand_points), self.encoder_object(object_points)], -1)

    def streams(self, frame_features: torch.Tensor, joint_states: torch.Tensor) -> CordvipStreams:
        robot, obj = frame_features.split(self.pointnet_dim, dim=-1)
        hand = self.hand_projection(joint_states[..., :HAND_JOINTS])
        arm = self.arm_projection(joint_states[..., HAND_JOINTS:])
        return CordvipStreams(
            robot=robot + self.attention_robot(robot, obj),
            object=obj + self.attention_object(obj, robot),
            hand=hand + self.attention_hand(hand, arm),
            arm=arm + self.attention_arm(arm, hand),
        )

    def fuse_window(self, frame_features: torch.Tensor, joint_states: torch.Tensor) -> torch.Tensor:
        return self.streams(frame_features, joint_states).condition()


class Dp3Encoder(ObservationEncoder):
    """DP3: one scene cloud per frame through PointNet, plus a joint-state MLP, concatenated.

    Deviation from DP3 itself: the harness's n_obs_steps (4) and PointNet width are used so the
    comparison with CordViP varies only the encoder.
    """

    frame_sources = ("scene_point_cloud",)
    frame_modules = ("scene_encoder",)

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.scene_encoder = PointNet(config.pointnet_dim)
        hidden, out = config.dp3_state_mlp[:-1], config.dp3_state_mlp[-1]
        # DP3's state MLP ends in a ReLU, unlike create_fc.
        self.state_mlp = nn.Sequential(mlp(JOINT_DIM, hidden, out), nn.ReLU())
        self.frame_feature_dim = config.pointnet_dim
        self.condition_dim = config.n_obs_steps * (config.pointnet_dim + out)

    def encode_frames(self, *frame_inputs: torch.Tensor) -> torch.Tensor:
        (scene_points,) = frame_inputs
        return self.scene_encoder(scene_points)

    def fuse_window(self, frame_features: torch.Tensor, joint_states: torch.Tensor) -> torch.Tensor:
        per_frame = torch.cat([frame_features, self.state_mlp(joint_states)], dim=-1)
        return per_frame.flatten(start_dim=1)


class StateEncoder(ObservationEncoder):
    """State-based diffusion policy: normalized object pose and joint state, flattened.

    Like DP's low-dimensional policy, the observation itself is the global condition.
    """

    frame_sources = ("object_pose",)

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.frame_feature_dim = OBJECT_POSE_DIM
        self.condition_dim = config.n_obs_steps * (OBJECT_POSE_DIM + JOINT_DIM)

    def encode_frames(self, *frame_inputs: torch.Tensor) -> torch.Tensor:
        (object_pose,) = frame_inputs
        return object_pose

    def fuse_window(self, frame_features: torch.Tensor, joint_states: torch.Tensor) -> torch.Tensor:
        return torch.cat([frame_features, joint_states], dim=-1).flatten(start_dim=1)


def build_encoder(config: ModelConfig) -> ObservationEncoder:
    if config.method == "dp3":
        return Dp3Encoder(config)
    if config.method == "state_dp":
        return StateEncoder(config)
    return CordvipEncoder(config)


class ContactHead(nn.Module):
    """Per-frame contact map from concat(robot, object) features; raw values, no sigmoid."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.net = mlp(2 * config.pointnet_dim, config.contact_head_hidden, config.object_points)

    def forward(self, streams: CordvipStreams) -> torch.Tensor:
        return self.net(torch.cat([streams.robot, streams.object], dim=-1))


class CoordinationHeads(nn.Module):
    """Cross-prediction of the last observed joint state: arm from the hand stream and the
    clouds, hand from the arm stream and the clouds (normalized targets)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        in_dim = config.n_obs_steps * (2 * config.pointnet_dim + config.state_embed_dim)
        hidden = config.coordination_head_hidden
        self.arm_head = mlp(in_dim, hidden, JOINT_DIM - HAND_JOINTS)
        self.hand_head = mlp(in_dim, hidden, HAND_JOINTS)

    def forward(self, streams: CordvipStreams) -> tuple[torch.Tensor, torch.Tensor]:
        """(arm (B, 6), hand (B, 16)) predictions."""
        clouds = [streams.robot, streams.object]
        arm_input = torch.cat([*clouds, streams.hand], dim=-1).flatten(start_dim=1)
        hand_input = torch.cat([*clouds, streams.arm], dim=-1).flatten(start_dim=1)
        return self.arm_head(arm_input), self.hand_head(hand_input)
