"""Expert demonstrations, and the training set built from them through the point-cloud service.

`record_demos` plays a task's scripted expert on consecutive seeds and keeps the successful
episodes (the authors train on demonstrations that did the task). `build_dataset` turns them
into the authors' zarr layout (`cordvip.train.dataset.zarr_store`): the hand clouds, object
clouds and contact maps come from the project's one implementation of them, the Rust
point-cloud service, which this module starts as a child process on a free loopback port
(`PointCloudService`), registers the task's objects with (the simulator's ids and meshes) and
asks once per episode for `InteractionCloud` over the episode's frames, in chunks of at most
`MAX_FRAMES_PER_CALL`.

Object points: one object gets them all; two objects get the authors' split, the static one
`DEFAULT_STATIC_OBJECT_POINTS` and the moved one (the task's first object) the rest, so 824 +
200 of 1024. The gateway serves a model the same way when told `--object-points bowl=200`.

Scene clouds for the DP3 baseline (optional) come from depth rendered by replaying each
recorded frame's joint state and object poses in a cell, lifted and cropped by `SceneCloud`.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import grpc
import numpy as np
import zarr
from google.protobuf import wrappers_pb2

import cordvip.sim  # noqa: F401 - chooses the OpenGL back end before mujoco is imported
from cordvip.sim.cell import DEFAULT_IMAGE_SIZE, Cell, pose_matrix, quat_to_rotation
from cordvip.sim.expert import (
    ACTION_SOURCES,
    ArmInverseKinematics,
    ArmPush,
    Episode,
    Grasp,
    file_origin,
    run_episode,
)
from cordvip.sim.objects import ASSETS_DIR
from cordvip.sim.server import encode_intrinsics, encode_pose, object_models
from cordvip.sim.tasks import TASKS, Task
from cordvip.train.config import JOINT_DIM
from cordvip.train.dataset.synthetic import ACTION_LOOKAHEAD_FRAMES
from cordvip.train.dataset.zarr_store import write_dataset
from cordvip.v1 import pointcloud_pb2, pointcloud_pb2_grpc, types_pb2

REPOSITORY_ROOT = ASSETS_DIR.parent
BUILD_COMMAND = "cargo build --release -p cordvip"
POINTCLOUD_SERVICE_NAME = "cordvip.v1.PointCloudService"

# How demonstrations are recorded: the expert against a cell in this process (this module), or
# through the edge agent's recording path (cordvip.sim.edge_demos says what differs).
RECORD_VIA = ("in-process", "edge")
# What demonstrations `record_demos` records: the expert's own episodes; episodes from a
# missed first grasp on ("recovery"); episodes from a push of the arm on ("pushed", ArmPush),
# on its way to the toy, or on its way to the bowl with the toy in the hand ("carry-pushed");
# the carry of a toy that a grasp aimed off holds off-centre ("offset-hold").
DEMO_KINDS = ("nominal", "recovery", "pushed", "carry-pushed", "offset-hold")
# The push phase (ArmPush) of each pushed kind.
PUSH_KINDS = {"pushed": "approach", "carry-pushed": "carry"}
# The kinds only some experts can play: the tasks, and what the kind needs of the expert.
CARRY_NEED = ("an expert that carries an object to a place", ("pickplace",))
KIND_NEEDS = {
    "recovery": ("an expert that grasps again after a miss", ("pickplace",)),
    "carry-pushed": CARRY_NEED,
    "offset-hold": CARRY_NEED,
}
# Recovery demonstrations: how far off the first grasp aims, m, a length range that
# PickPlace's grasp mostly misses by (BENCHMARKS.md: it takes 1 cm in most directions, 2 cm in
# some), and the random stream beside a seed's placement that draws the aim error.
RECOVERY_AIM_ERROR_M = (0.015, 0.035)
RECOVERY_RNG_STREAM = 1
# Offset-hold demonstrations: how far off the first grasp aims, m, where the searched grasp
# still holds about half the time, so that the toy sits in the hand off where the expert's own
# grasp holds it (0.1-2.5 cm), toward the 4-7 cm off at which a closed-loop policy's grasp
# held it when it let go beside the bowl (BENCHMARKS.md); and its random stream.
OFFSET_HOLD_AIM_ERROR_M = (0.01, 0.03)
OFFSET_HOLD_RNG_STREAM = 4
# The aim error's lengths and random stream of each kind whose first grasp aims off.
AIMED_OFF_KINDS = {
    "recovery": (RECOVERY_AIM_ERROR_M, RECOVERY_RNG_STREAM),
    "offset-hold": (OFFSET_HOLD_AIM_ERROR_M, OFFSET_HOLD_RNG_STREAM),
}
# Pushed demonstrations: how far the arm is pushed, m, horizontally, the range by which a
# closed-loop policy's grasps were measured off the toy (1.2-6.0 cm, BENCHMARKS.md); the
# control steps a push may start at, so that it lands while the hand travels to the hover or
# goes down to the object and is undone before the hand closes; and its random stream.
PUSH_OFFSET_M = (0.015, 0.05)
PUSH_START_STEPS = (1, 7)
PUSH_RNG_STREAM = 2
# Carry-pushed demonstrations: pushes of up to 8 cm, about the 3-8 cm by which closed-loop
# policies let go of the toy outside the bowl's wall (BENCHMARKS.md), starting within the
# first steps of the carry (5-10 steps at the travel speed), so that most of the way back is
# still travel; and their random stream.
CARRY_PUSH_OFFSET_M = (0.02, 0.08)
CARRY_PUSH_START_STEPS = (0, 3)
CARRY_PUSH_RNG_STREAM = 3
# make-bundle plays the other kinds' demonstrations on seeds from its first seed + these,
# clear of the demonstrations' own, of each other's and of the evaluations' (BENCHMARKS.md's
# start at 100).
RECOVERY_SEED_OFFSET = 10_000
PUSHED_SEED_OFFSET = 20_000
CARRY_PUSHED_SEED_OFFSET = 30_000
OFFSET_HOLD_SEED_OFFSET = 40_000
EXTRA_DEMO_SEED_OFFSETS = {
    "recovery": RECOVERY_SEED_OFFSET,
    "pushed": PUSHED_SEED_OFFSET,
    "carry-pushed": CARRY_PUSHED_SEED_OFFSET,
    "offset-hold": OFFSET_HOLD_SEED_OFFSET,
}

# The authors' static object in two-object tasks (their evaluation script): 200 points.
DEFAULT_STATIC_OBJECT_POINTS = 200
DEFAULT_CLOUD_POINTS = 1024
# The service refuses requests of more frames than its `--max-frames` (512 by default) and
# messages over `--max-message-bytes` (16 MiB); 128 frames of 1024 + 1024 points with contact
# maps are 3.7 MB, like the edge recorder's batches.
MAX_FRAMES_PER_CALL = 128
MESSAGE_LIMIT_BYTES = 16 * 1024 * 1024
# A 320 x 240 float32 depth frame is 0.3 MB.
SCENE_FRAMES_PER_CALL = 16

SERVICE_START_TIMEOUT_S = 60.0
SERVICE_STOP_TIMEOUT_S = 10.0
HEALTH_POLL_S = 0.1
CALL_TIMEOUT_S = 300.0
# The service recentres a mesh on its area-weighted surface centroid, as the simulator does;
# the two computations may differ by rounding only.
CENTROID_TOLERANCE_M = 1e-6
# grpc.health.v1: HealthCheckRequest {string service = 1} and HealthCheckResponse
# {ServingStatus status = 1} have the wire format of StringValue and Int32Value, which saves
# a dependency on grpcio-health-checking for one call.
HEALTH_CHECK_METHOD = "/grpc.health.v1.Health/Check"
HEALTH_SERVING = 1

# The paper's scene-cloud box starts 0.1 m above the base, below which their table lies; the
# simulated table top is the base plane z = 0, so this box starts just above it and spans the
# tasks' placement regions (cordvip.sim.tasks) and the hand's moves above them.
SIM_SCENE_CROP = {"min_m": (-0.40, -0.80, 0.005), "max_m": (0.20, -0.35, 0.50)}

MODES = {
    "fps": pointcloud_pb2.HAND_SAMPLING_MODE_FPS,
    "fixed": pointcloud_pb2.HAND_SAMPLING_MODE_FIXED,
}
MODE_NAMES = {value: name for name, value in MODES.items()}

Log = Callable[[str], None]


class DemoError(RuntimeError):
    """Recording or building failed; the message says which step and why."""


def _quiet(_: str) -> None:
    pass


# ---- recording ----------------------------------------------------------------------------


@dataclass
class RecordedDemos:
    task: str
    episodes: list[Episode]
    # Seeds whose episode failed and was left out.
    skipped_seeds: list[int] = field(default_factory=list)

    @property
    def seeds(self) -> list[int]:
        return [episode.seed for episode in self.episodes]


def first_aim_error(seed: int, kind: str = "recovery") -> np.ndarray:
    """The first grasp's aim error of a recovery or offset-hold demonstration: horizontal, its
    direction and length (within the kind's AIMED_OFF_KINDS range) drawn from the seed."""
    lengths_m, stream = AIMED_OFF_KINDS[kind]
    rng = np.random.default_rng([seed, stream])
    direction_rad = rng.uniform(0.0, 2.0 * np.pi)
    length_m = rng.uniform(*lengths_m)
    return length_m * np.array([np.cos(direction_rad), np.sin(direction_rad), 0.0])


def arm_push(seed: int, phase: str = "approach") -> ArmPush:
    """The push of a pushed ("approach") or carry-pushed ("carry") demonstration: horizontal,
    its direction, length (within PUSH_OFFSET_M, CARRY_PUSH_OFFSET_M) and start step (within
    PUSH_START_STEPS, CARRY_PUSH_START_STEPS) drawn from the seed."""
    carry = phase == "carry"
    rng = np.random.default_rng([seed, CARRY_PUSH_RNG_STREAM if carry else PUSH_RNG_STREAM])
    direction_rad = rng.uniform(0.0, 2.0 * np.pi)
    length_m = rng.uniform(*(CARRY_PUSH_OFFSET_M if carry else PUSH_OFFSET_M))
    first, last = CARRY_PUSH_START_STEPS if carry else PUSH_START_STEPS
    start_step = int(rng.integers(first, last + 1))
    offset_m = length_m * np.array([np.cos(direction_rad), np.sin(direction_rad), 0.0])
    return ArmPush(start_step, offset_m, phase=phase)


def record_demos(
    task_name: str,
    count: int,
    first_seed: int = 0,
    max_seeds: int | None = None,
    log: Log = _quiet,
    kind: str = "nominal",
    grasp: Grasp | None = None,
) -> RecordedDemos:
    """`count` successful expert episodes of `kind` from seeds `first_seed`, `first_seed + 1`, ...

    Failed episodes are skipped; more than `max_seeds` (default 2 x count, 6 x for the kinds
    whose first grasp aims off) seeds tried is an error, so a broken expert cannot loop for
    ever.

    - "recovery": each episode's first grasp aims off by `first_aim_error(seed)` and the
      episode is kept from the step at which the expert finds its hand empty, so that the
      policy learns to grasp again without learning to aim off; episodes whose first grasp
      held anyway are skipped too. Only PickPlace's expert retries a grasp.
    - "pushed": the arm is pushed off the expert's path by `arm_push(seed)` and brought back;
      the episode is kept from the step at which the whole push is in the observation, so that
      the policy sees the way back from a state off the path without seeing the push.
    - "carry-pushed": the same with `arm_push(seed, "carry")`, while the hand carries the toy
      to the bowl; the expert lets go only once the hand is back over it. PickPlace only.
    - "offset-hold": the first grasp aims off by `first_aim_error(seed, "offset-hold")`; when
      it holds, the episode is kept from the step the hand sets off for the bowl, so that the
      policy sees the toy carried off-centre in the hand and let go over the bowl (the expert
      aims the toy, not the hand) without seeing the aimed-off grasp; episodes whose first
      grasp missed are skipped. PickPlace only.

    `grasp` replaces the task's own grasp in every episode (ScriptedExpert).
    """
    if task_name not in TASKS:
        raise DemoError(f"unknown task {task_name!r} (known: {', '.join(TASKS)})")
    if count <= 0:
        raise DemoError(f"the number of demonstrations must be positive, got {count}")
    if kind not in DEMO_KINDS:
        raise DemoError(f"demonstration kind {kind!r} is not one of {', '.join(DEMO_KINDS)}")
    needs, tasks = KIND_NEEDS.get(kind, ("", tuple(TASKS)))
    if task_name not in tasks:
        raise DemoError(f"{task_name}: {kind} demonstrations need {needs} ({', '.join(tasks)})")
    aimed_off = kind in AIMED_OFF_KINDS
    max_seeds = (6 if aimed_off else 2) * count if max_seeds is None else max_seeds
    label = "demo" if kind == "nominal" else f"{kind} demo"
    ik = ArmInverseKinematics()
    demos = RecordedDemos(task_name, [])
    seed = first_seed
    while len(demos.episodes) < count:
        if seed - first_seed >= max_seeds:
            raise DemoError(
                f"{task_name}: only {len(demos.episodes)} of {count} {label}s succeeded"
                f" in {max_seeds} seeds from {first_seed}"
            )
        started = time.perf_counter()
        aim_error_m = first_aim_error(seed, kind) if aimed_off else None
        phase = PUSH_KINDS.get(kind)
        push = None if phase is None else arm_push(seed, phase)
        episode = run_episode(task_name, seed, ik, aim_error_m=aim_error_m, push=push, grasp=grasp)
        kept, verdict = _kept_part(kind, episode, aim_error_m, push)
        log(
            f"{label} {len(demos.episodes) + (kept is not None)}/{count}: {task_name} seed {seed},"
            f" {(kept or episode).steps} steps, {verdict} ({time.perf_counter() - started:.1f} s)"
        )
        if kept is not None:
            demos.episodes.append(kept)
        else:
            demos.skipped_seeds.append(seed)
        seed += 1
    return demos


def _kept_part(
    kind: str, episode: Episode, aim_error_m: np.ndarray | None, push: ArmPush | None
) -> tuple[Episode | None, str]:
    """The part of an episode of `kind` that `record_demos` keeps (None: skipped), and why."""
    first_held = not episode.missed_grasps_at
    if not episode.success:
        return None, "FAILED, skipped"
    if kind == "recovery":
        if first_held:
            return None, "first grasp held, skipped"
        return (
            episode.since(episode.missed_grasps_at[0]),
            f"kept from step {episode.missed_grasps_at[0]} (the missed grasp)",
        )
    # A success has carried the toy, so its carry has begun and its push has happened.
    if kind == "offset-hold" and episode.carry_from is not None and aim_error_m is not None:
        if not first_held:
            return None, "first grasp missed, skipped"
        return episode.since(episode.carry_from), (
            f"kept from step {episode.carry_from} (the carry; the grasp aimed"
            f" {100 * np.linalg.norm(aim_error_m):.1f} cm off held)"
        )
    if push is not None and episode.push_recovering_from is not None:
        return episode.since(episode.push_recovering_from), (
            f"kept from step {episode.push_recovering_from} (pushed"
            f" {100 * np.linalg.norm(push.offset_m):.1f} cm from step {push.start_step}"
            f" of the {push.phase})"
        )
    return episode, "kept"


# ---- the point-cloud service as a child process -------------------------------------------


def find_cordvip_binary(explicit: Path | None = None) -> Path:
    """The `cordvip` binary: `explicit`, else target/{release,debug}/cordvip of this checkout
    (under $CARGO_TARGET_DIR when set)."""
    if explicit is not None:
        if explicit.is_file() and os.access(explicit, os.X_OK):
            return explicit
        raise DemoError(f"--cordvip {explicit}: no executable file there (build: {BUILD_COMMAND})")
    target = Path(os.environ.get("CARGO_TARGET_DIR", "target"))
    if not target.is_absolute():
        target = REPOSITORY_ROOT / target
    for profile in ("release", "debug"):
        candidate = target / profile / "cordvip"
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return candidate
    raise DemoError(
        f"no cordvip binary under {target}/release or {target}/debug: build it with"
        f" `{BUILD_COMMAND}` (or pass --cordvip PATH)"
    )


def free_loopback_port() -> int:
    return free_loopback_ports(1)[0]


def free_loopback_ports(count: int) -> list[int]:
    """`count` distinct free loopback ports: every probe stays bound until all are chosen, so
    the kernel cannot hand one port out twice to services started together."""
    with ExitStack() as probes:
        ports = []
        for _ in range(count):
            probe = probes.enter_context(socket.socket(socket.AF_INET, socket.SOCK_STREAM))
            probe.bind(("127.0.0.1", 0))
            ports.append(int(probe.getsockname()[1]))
        return ports


class PointCloudService:
    """`cordvip serve pointcloud` on a free loopback port, SERVING while the context is open.

    Leaving the context (normally or by an exception) sends SIGTERM and waits for the process;
    one that does not stop within SERVICE_STOP_TIMEOUT_S is killed. `flags` go to the service
    after `--listen` (e.g. `--hand-points 512`: defaults for requests that name no size).
    """

    def __init__(self, binary: Path, flags: Sequence[str] = ()) -> None:
        self.binary = binary
        self.flags = list(flags)
        self.address = ""
        self.returncode: int | None = None
        self._process: subprocess.Popen | None = None
        self._output: IO[bytes] | None = None
        self.channel: grpc.Channel | None = None

    def __enter__(self) -> PointCloudService:
        self.start()
        return self

    def __exit__(self, *_: object) -> None:
        self.stop()

    @property
    def stub(self) -> pointcloud_pb2_grpc.PointCloudServiceStub:
        if self.channel is None:
            raise DemoError("the point-cloud service is not running")
        return pointcloud_pb2_grpc.PointCloudServiceStub(self.channel)

    def start(self) -> None:
        # The service names its bound port only in its log, so the port is chosen here; should
        # another process take it first, the service exits with its "cannot bind" message.
        self.address = f"127.0.0.1:{free_loopback_port()}"
        # Its log goes to a file, read back when it fails to start, so a full pipe can never
        # block it.
        self._output = tempfile.TemporaryFile()  # noqa: SIM115 - closed in stop()
        command = [str(self.binary), "serve", "pointcloud", "--listen", self.address, *self.flags]
        try:
            self._process = subprocess.Popen(
                command,
                stdin=subprocess.DEVNULL,
                stdout=self._output,
                stderr=subprocess.STDOUT,
            )
            self.channel = grpc.insecure_channel(
                self.address,
                options=[
                    ("grpc.max_send_message_length", MESSAGE_LIMIT_BYTES),
                    ("grpc.max_receive_message_length", MESSAGE_LIMIT_BYTES),
                ],
            )
            self._wait_serving()
        except BaseException:
            self.stop()
            raise

    def _wait_serving(self) -> None:
        check = self.channel.unary_unary(
            HEALTH_CHECK_METHOD,
            request_serializer=wrappers_pb2.StringValue.SerializeToString,
            response_deserializer=wrappers_pb2.Int32Value.FromString,
        )
        request = wrappers_pb2.StringValue(value=POINTCLOUD_SERVICE_NAME)
        deadline = time.monotonic() + SERVICE_START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self._process.poll() is not None:
                raise DemoError(
                    f"{self.binary} serve pointcloud exited with status"
                    f" {self._process.returncode} before serving: {self.output_tail()}"
                )
            try:
                if check(request, timeout=1.0).value == HEALTH_SERVING:
                    return
            except grpc.RpcError:
                pass  # not listening yet, or NOT_SERVING while it samples the robot
            time.sleep(HEALTH_POLL_S)
        raise DemoError(
            f"the point-cloud service at {self.address} was not SERVING within"
            f" {SERVICE_START_TIMEOUT_S:.0f} s: {self.output_tail()}"
        )

    def output_tail(self, max_bytes: int = 2000) -> str:
        if self._output is None:
            return ""
        self._output.flush()
        self._output.seek(0)
        text = self._output.read().decode(errors="replace").strip()
        return text[-max_bytes:] or "(no output)"

    def stop(self) -> None:
        if self.channel is not None:
            self.channel.close()
            self.channel = None
        if self._process is not None:
            if self._process.poll() is None:
                self._process.send_signal(signal.SIGTERM)
                try:
                    self._process.wait(timeout=SERVICE_STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    self._process.kill()
                    self._process.wait(timeout=SERVICE_STOP_TIMEOUT_S)
            self.returncode = self._process.returncode
            self._process = None
        if self._output is not None:
            self._output.close()
            self._output = None


# ---- wire conversions ---------------------------------------------------------------------


def encode_array(values: np.ndarray) -> types_pb2.FloatArray:
    values = np.ascontiguousarray(values, dtype="<f4")
    return types_pb2.FloatArray(shape=list(values.shape), data=values.tobytes())


def decode_array(
    field_name: str, array: types_pb2.FloatArray, expected_shape: Sequence[int]
) -> np.ndarray:
    shape = tuple(array.shape)
    if shape != tuple(expected_shape):
        raise DemoError(f"{field_name}: shape {list(shape)}, expected {list(expected_shape)}")
    if len(array.data) != 4 * int(np.prod(shape)):
        raise DemoError(
            f"{field_name}: {len(array.data)} bytes of data for shape {list(shape)} float32"
        )
    return np.frombuffer(array.data, dtype="<f4").reshape(shape).astype(np.float32)


def pose_message(pose_xyz_wxyz: np.ndarray) -> types_pb2.Pose:
    x, y, z, qw, qx, qy, qz = (float(v) for v in pose_xyz_wxyz)
    return types_pb2.Pose(
        translation_m=types_pb2.Vec3(x=x, y=y, z=z),
        rotation=types_pb2.Quaternion(w=qw, x=qx, y=qy, z=qz),
    )


def _call(what: str, call: Callable[[], Any]) -> Any:
    try:
        return call()
    except grpc.RpcError as err:
        raise DemoError(f"point-cloud service {what}: {err.code().name}: {err.details()}") from err


# ---- building the dataset -----------------------------------------------------------------


@dataclass(frozen=True)
class CloudSettings:
    """How the training set's clouds are made."""

    hand_points: int = DEFAULT_CLOUD_POINTS
    # Object points per frame, over all of the task's objects.
    object_points: int = DEFAULT_CLOUD_POINTS
    static_object_points: int = DEFAULT_STATIC_OBJECT_POINTS
    hand_sampling_mode: str = "fps"
    # Points of the DP3 baseline's scene cloud; 0 = no scene clouds.
    scene_points: int = 0
    image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE

    def object_budgets(self, task: Task) -> dict[str, int]:
        """Points per object, in the task's object order (the moved object first)."""
        ids = [scene_object.object_id for scene_object in task.objects]
        if len(ids) == 1:
            return {ids[0]: self.object_points}
        if len(ids) != 2:
            raise DemoError(f"{task.name}: no point split for {len(ids)} objects")
        moved = self.object_points - self.static_object_points
        if moved <= 0 or self.static_object_points <= 0:
            raise DemoError(
                f"{task.name}: {self.object_points} object points cannot give the static"
                f" {ids[1]} {self.static_object_points} and the moved {ids[0]} the rest"
            )
        return {ids[0]: moved, ids[1]: self.static_object_points}

    def frames_per_call(self) -> int:
        frame_bytes = 4 * (3 * self.hand_points + 4 * self.object_points + JOINT_DIM)
        # Half the limit leaves room for the poses and framing.
        return max(1, min(MAX_FRAMES_PER_CALL, MESSAGE_LIMIT_BYTES // (2 * frame_bytes)))


@dataclass
class EpisodeArrays:
    hand_point_cloud: np.ndarray  # (T, N, 3)
    object_point_cloud: np.ndarray  # (T, M, 3)
    contact_map: np.ndarray  # (T, M)
    scene_point_cloud: np.ndarray | None  # (T, S, 3)


def register_objects(stub: pointcloud_pb2_grpc.PointCloudServiceStub, task: Task) -> None:
    """Registers the task's meshes under the simulator's ids and checks that the service's
    model frame is the simulator's (its poses are of the same centred frame)."""
    for scene_object, model in zip(task.objects, object_models(task), strict=True):
        reply = _call(
            f"RegisterObject {model.object_id}",
            lambda model=model: stub.RegisterObject(
                pointcloud_pb2.RegisterObjectRequest(model=model), timeout=CALL_TIMEOUT_S
            ),
        )
        offset = reply.source_from_centre_m
        service_centre = np.array([offset.x, offset.y, offset.z])
        sim_centre = scene_object.mesh().surface_centroid()
        if np.max(np.abs(service_centre - sim_centre)) > CENTROID_TOLERANCE_M:
            raise DemoError(
                f"{model.object_id}: the service centres the mesh at {service_centre.tolist()},"
                f" the simulator at {sim_centre.tolist()}; their poses would not agree"
            )


def interaction_clouds(
    stub: pointcloud_pb2_grpc.PointCloudServiceStub,
    episode: Episode,
    budgets: dict[str, int],
    settings: CloudSettings,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hand clouds, object clouds and contact maps of every frame of `episode`."""
    object_points = sum(budgets.values())
    hand, objects, contact = [], [], []
    chunk = settings.frames_per_call()
    for start in range(0, episode.steps, chunk):
        stop = min(start + chunk, episode.steps)
        frames = stop - start
        request = pointcloud_pb2.InteractionCloudRequest(
            joint_positions=encode_array(episode.joint_state[start:stop]),
            objects=[
                pointcloud_pb2.ObjectTrack(
                    object_id=object_id,
                    object_in_base=[
                        pose_message(p) for p in episode.object_poses[object_id][start:stop]
                    ],
                    num_points=points,
                )
                for object_id, points in budgets.items()
            ],
            mode=MODES[settings.hand_sampling_mode],
            hand_points=settings.hand_points,
            with_contact_map=True,
        )
        what = f"InteractionCloud ({episode.task} seed {episode.seed}, frames {start}..{stop})"
        reply = _call(
            what, lambda request=request: stub.InteractionCloud(request, timeout=CALL_TIMEOUT_S)
        )
        if reply.mode != request.mode:
            raise DemoError(
                f"{what}: InteractionCloudReply.mode is {MODE_NAMES.get(reply.mode, reply.mode)},"
                f" {settings.hand_sampling_mode} was asked for"
            )
        hand.append(
            decode_array(
                "InteractionCloudReply.hand_points",
                reply.hand_points,
                (frames, settings.hand_points, 3),
            )
        )
        objects.append(
            decode_array(
                "InteractionCloudReply.object_points",
                reply.object_points,
                (frames, object_points, 3),
            )
        )
        contact.append(
            decode_array("InteractionCloudReply.contact", reply.contact, (frames, object_points))
        )
    return np.concatenate(hand), np.concatenate(objects), np.concatenate(contact)


def replay_depth(cell: Cell, task: Task, episode: Episode) -> list[np.ndarray]:
    """Depth of every recorded frame, rendered with the robot and objects put where they were.

    Depth depends on geometry only, so putting the recorded state back frame by frame (no
    physics) shows the camera what it saw while the episode ran.
    """
    depths = []
    for t in range(episode.steps):
        for scene_object in task.objects:
            pose = episode.object_poses[scene_object.object_id][t]
            object_in_base = pose_matrix(quat_to_rotation(pose[3:]), pose[:3])
            cell.place_object(
                scene_object.object_id,
                object_in_base[:3, :3],
                file_origin(object_in_base, scene_object),
            )
        cell.set_joint_positions(episode.joint_state[t])
        depth, _ = cell.render(with_color=False)
        depths.append(depth)
    return depths


def scene_clouds(
    stub: pointcloud_pb2_grpc.PointCloudServiceStub,
    cell: Cell,
    task: Task,
    episode: Episode,
    scene_points: int,
) -> np.ndarray:
    depths = replay_depth(cell, task, episode)
    k = cell.intrinsics
    crop = types_pb2.WorkspaceBox(
        **{
            bound: types_pb2.Vec3(**dict(zip("xyz", corner, strict=True)))
            for bound, corner in SIM_SCENE_CROP.items()
        }
    )
    frame_template = {
        "camera_id": "sim-rgbd",
        "intrinsics": encode_intrinsics(k),
        "camera_in_base": encode_pose(cell.camera_in_base()),
    }
    clouds = []
    for start in range(0, len(depths), SCENE_FRAMES_PER_CALL):
        batch = depths[start : start + SCENE_FRAMES_PER_CALL]
        request = pointcloud_pb2.SceneCloudRequest(
            frames=[
                types_pb2.RgbdFrame(
                    **frame_template,
                    depth=types_pb2.DepthImage(
                        encoding=types_pb2.DEPTH_ENCODING_FLOAT32_M,
                        width=k.width,
                        height=k.height,
                        data=depth.astype("<f4").tobytes(),
                    ),
                )
                for depth in batch
            ],
            crop=crop,
            num_points=scene_points,
        )
        what = f"SceneCloud ({episode.task} seed {episode.seed}, frames from {start})"
        reply = _call(
            what, lambda request=request: stub.SceneCloud(request, timeout=CALL_TIMEOUT_S)
        )
        clouds.append(
            decode_array("SceneCloudReply.points", reply.points, (len(batch), scene_points, 3))
        )
    return np.concatenate(clouds)


@dataclass
class DatasetSummary:
    """What `build_dataset` wrote and how; JSON-able with `to_dict`."""

    path: str
    task: str
    seeds: list[int]
    skipped_seeds: list[int]
    episode_steps: list[int]
    hand_points: int
    object_points: dict[str, int]
    scene_points: int
    hand_sampling_mode: str
    pointcloud_service: dict[str, Any]
    wall_s: float
    # How the demonstrations were recorded: "in-process" (record_demos) or "edge"
    # (cordvip.sim.edge_demos).
    recorded_via: str = "in-process"
    # Each frame's action: the measured state `action_lookahead_frames` on, or the expert's
    # commanded targets (expert.ACTION_SOURCES).
    action_source: str = "measured"
    action_lookahead_frames: int = ACTION_LOOKAHEAD_FRAMES

    @property
    def frames(self) -> int:
        return sum(self.episode_steps)

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "task": self.task,
            "episodes": len(self.seeds),
            "frames": self.frames,
            "seeds": self.seeds,
            "skipped_seeds": self.skipped_seeds,
            "episode_steps": self.episode_steps,
            "hand_points": self.hand_points,
            "object_points": self.object_points,
            "scene_points": self.scene_points,
            "hand_sampling_mode": self.hand_sampling_mode,
            "pointcloud_service": self.pointcloud_service,
            "recorded_via": self.recorded_via,
            "action_source": self.action_source,
            "action_lookahead_frames": self.action_lookahead_frames,
            "wall_s": round(self.wall_s, 1),
        }


def describe_service(stub: pointcloud_pb2_grpc.PointCloudServiceStub) -> dict[str, Any]:
    """The service settings a dataset depends on (its seed fixes the link surface samples)."""
    description = _call(
        "Describe",
        lambda: stub.Describe(pointcloud_pb2.DescribeRequest(), timeout=CALL_TIMEOUT_S),
    )
    return {
        "seed": int(description.seed),
        "samples_per_link": int(description.samples_per_link),
        "hand_links": list(description.hand_links),
        "base_link": description.base_link,
    }


def build_dataset(
    path: Path,
    demos: RecordedDemos,
    binary: Path,
    settings: CloudSettings = CloudSettings(),
    log: Log = _quiet,
    action_lookahead_frames: int = ACTION_LOOKAHEAD_FRAMES,
    action_source: str = "measured",
) -> DatasetSummary:
    """Writes `demos` to `path` in the authors' layout, clouds made by the service `binary`.
    Each frame's action is, from `action_source` (ACTION_SOURCES), the measured state
    `action_lookahead_frames` frames on (the authors' rule and 2, the defaults) or the targets
    the expert commanded at the frame."""
    if not demos.episodes:
        raise DemoError("no demonstrations to build a dataset from")
    if action_source not in ACTION_SOURCES:
        raise DemoError(
            f"action source {action_source!r} is not one of {', '.join(ACTION_SOURCES)}"
        )
    if settings.hand_sampling_mode not in MODES:
        raise DemoError(
            f"hand sampling mode {settings.hand_sampling_mode!r} is not one of {', '.join(MODES)}"
        )
    started = time.perf_counter()
    task = TASKS[demos.task]()
    budgets = settings.object_budgets(task)
    moved_object = task.objects[0].object_id
    per_episode: list[EpisodeArrays] = []
    cell = Cell(task.objects, image_size=settings.image_size) if settings.scene_points else None
    try:
        with PointCloudService(binary) as service:
            stub = service.stub
            description = describe_service(stub)
            register_objects(stub, task)
            log(f"point-cloud service {service.address} serving (seed {description['seed']})")
            for index, episode in enumerate(demos.episodes, start=1):
                hand, objects, contact = interaction_clouds(stub, episode, budgets, settings)
                scene = (
                    scene_clouds(stub, cell, task, episode, settings.scene_points)
                    if cell is not None
                    else None
                )
                per_episode.append(EpisodeArrays(hand, objects, contact, scene))
                log(
                    f"clouds {index}/{len(demos.episodes)}: seed {episode.seed},"
                    f" {episode.steps} frames"
                )
    finally:
        if cell is not None:
            cell.close()

    data = {
        "hand_point_cloud": np.concatenate([e.hand_point_cloud for e in per_episode]),
        "object_point_cloud": np.concatenate([e.object_point_cloud for e in per_episode]),
        "contact_map": np.concatenate([e.contact_map for e in per_episode]),
        "joint_state": np.concatenate([e.joint_state for e in demos.episodes]),
        "joint_action": np.concatenate(
            [e.action_labels(action_source, action_lookahead_frames) for e in demos.episodes]
        ),
        "object_pose": np.concatenate([e.object_poses[moved_object] for e in demos.episodes]),
    }
    if settings.scene_points:
        data["scene_point_cloud"] = np.concatenate([e.scene_point_cloud for e in per_episode])
    episode_ends = np.cumsum([episode.steps for episode in demos.episodes])
    write_dataset(
        path,
        data,
        episode_ends,
        hand_sampling_mode=settings.hand_sampling_mode,
        scene_crop=SIM_SCENE_CROP if settings.scene_points else None,
    )
    summary = DatasetSummary(
        path=str(path),
        task=demos.task,
        seeds=demos.seeds,
        skipped_seeds=demos.skipped_seeds,
        episode_steps=[episode.steps for episode in demos.episodes],
        hand_points=settings.hand_points,
        object_points=budgets,
        scene_points=settings.scene_points,
        hand_sampling_mode=settings.hand_sampling_mode,
        pointcloud_service=description,
        wall_s=time.perf_counter() - started,
        action_source=action_source,
        action_lookahead_frames=action_lookahead_frames,
    )
    # Provenance beside the arrays; readers of the authors' layout ignore extra attributes.
    zarr.open_group(store=str(path), mode="r+").attrs["cordvip_sim_demos"] = summary.to_dict()
    log(f"dataset {path}: {len(demos.episodes)} episodes, {summary.frames} frames")
    return summary
