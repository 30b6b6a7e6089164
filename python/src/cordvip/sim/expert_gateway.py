"""The scripted expert as a `cordvip.v1.Gateway`, so that the edge agent records demonstrations.

`cordvip-sim serve --expert-gateway ADDR` serves it beside the SimulatedCell, in the same
process, and `cordvip edge --drivers sim --gateway ADDR --record DIR ...` then records the
expert's episodes through the agent's own recording path. The expert reads the cell's state
directly (the SimulationLoop's current episode: its task, its id and `observe(cell)`), as the
in-process recorder `run_episode` does, so the cell is the one source of truth for the task,
the episode and the object poses; an agent's observation only says when a control step is and
which one a chunk answers, whatever poses it carries (`--sim-poses tracked` sends none).

Session: the hello is answered with SessionAccepted (a window of one observation); every
observation with one ActionChunk of one step, the expert's next 22 absolute targets (hand first,
radians), due one control period after the observation's capture time. The period is the
cell's control period in wall seconds (CONTROL_PERIOD_S over the real-time factor), so the
agent must observe at the cell's control rate (`--rate-hz 5` at real-time factor 1, the
authors' rate). The agent moves to the target by interpolating at its servo rate, as
`run_episode` interpolates between control steps, and records it as the action of the frame
the observation came from. Once the script has ended, SETTLE_STEPS chunks hold its last target
and the next observation is answered with a StopCommand, which ends the agent's episode (the
agent then asks the cell for its verdict); an episode the cell judges successful earlier is
ended by the agent itself.

The script restarts whenever the cell's episode changes (every Reset of the cell: the agent
resets it for each of its `--episodes`) and after Gateway.Reset.

RegisterObject is forwarded to the point-cloud service named by `--expert-pointcloud`, as the
real gateway fans it out to its replicas, so that an agent recording with `--pointcloud` at that
service finds the objects there; without one it is acknowledged, nothing here computes clouds.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterator
from concurrent import futures
from dataclasses import dataclass

import grpc
import numpy as np
from google.protobuf import duration_pb2, timestamp_pb2

from cordvip.sim.expert import (
    SETTLE_STEPS,
    ArmInverseKinematics,
    Observation,
    ScriptedExpert,
    observe,
)
from cordvip.sim.server import RequestError, SimulationLoop
from cordvip.sim.tasks import CONTROL_PERIOD_S, Task
from cordvip.train.config import JOINT_DIM
from cordvip.v1 import (
    edge_pb2,
    gateway_pb2,
    gateway_pb2_grpc,
    pointcloud_pb2,
    pointcloud_pb2_grpc,
    types_pb2,
)

LOG = logging.getLogger(__name__)

EXPERT_MODEL_ID = "scripted-expert"
# The expert answers each observation by itself: a window of one.
EXPERT_N_OBS_STEPS = 1
# Observations carry a depth frame (0.3 MB at 320 x 240); the agent's own limit is 16 MiB.
MESSAGE_LIMIT_BYTES = 16 * 1024 * 1024
REGISTER_TIMEOUT_S = 30.0
WORKERS = 4


@dataclass
class _Script:
    """The expert's run over one episode of the cell."""

    episode_id: str
    expert: ScriptedExpert
    # The target held once the script has ended; the start position until it moves.
    last_targets_rad: np.ndarray
    settle_steps_left: int = SETTLE_STEPS


class ExpertGateway(gateway_pb2_grpc.GatewayServicer):
    """Session, Reset and RegisterObject of `cordvip.v1.Gateway`, answered by the scripted
    expert on `loop`'s cell; Act and ModelInfo stay UNIMPLEMENTED (the agent does not call
    them)."""

    def __init__(self, loop: SimulationLoop, pointcloud_address: str | None = None) -> None:
        self._loop = loop
        self._ik = ArmInverseKinematics()
        # Held while the expert runs: the script and its inverse kinematics are one state,
        # whichever gRPC thread an observation arrives on.
        self._lock = threading.Lock()
        self._script: _Script | None = None
        self._step_period_s = CONTROL_PERIOD_S / loop.real_time_factor
        self._pointcloud_address = pointcloud_address
        self._pointcloud = (
            grpc.insecure_channel(
                pointcloud_address,
                options=[("grpc.max_send_message_length", MESSAGE_LIMIT_BYTES)],
            )
            if pointcloud_address
            else None
        )

    def close(self) -> None:
        if self._pointcloud is not None:
            self._pointcloud.close()
            self._pointcloud = None

    def next_targets(self) -> np.ndarray | None:
        """The expert's next 22 targets on the cell's current episode, radians; None once the
        script and its settling steps are over."""

        def read() -> tuple[str, Task, Observation]:
            episode = self._loop.episode()
            return episode.episode_id, episode.task, observe(episode.cell)

        # The cell is read on its simulation thread; the expert solves on this one, so the
        # physics does not wait for the inverse kinematics.
        episode_id, task, observation = self._loop.call(read)
        with self._lock:
            script = self._script
            if script is None or script.episode_id != episode_id:
                try:
                    expert = ScriptedExpert(task, self._ik)
                except ValueError as err:
                    raise RequestError(grpc.StatusCode.FAILED_PRECONDITION, str(err)) from err
                script = _Script(episode_id, expert, observation.joints_rad.copy())
                self._script = script
                LOG.info("scripted expert: %s episode %s started", task.name, episode_id)
            targets = script.expert.act(observation)
            if targets is not None:
                script.last_targets_rad = targets
                return targets
            if script.settle_steps_left > 0:
                script.settle_steps_left -= 1
                return script.last_targets_rad.copy()
            return None

    def answer(self, session_id: str, observation: types_pb2.Observation) -> edge_pb2.GatewayToEdge:
        """A chunk, a StopCommand once the script is over, or a StepError saying why not."""
        try:
            if not observation.HasField("capture_time"):
                raise RequestError(
                    grpc.StatusCode.INVALID_ARGUMENT,
                    "Observation.capture_time is required: the expert's step is due one"
                    " control period after it",
                )
            targets = self.next_targets()
        except RequestError as err:
            return _step_error(observation.seq, err.code, str(err))
        except Exception as err:  # a broken step must not end the agent's stream
            LOG.exception("scripted expert failed on observation %d", observation.seq)
            return _step_error(
                observation.seq, grpc.StatusCode.INTERNAL, f"scripted expert error: {err}"
            )
        if targets is None:
            return edge_pb2.GatewayToEdge(
                stop=edge_pb2.StopCommand(reason="the scripted expert has finished its script")
            )
        due = timestamp_pb2.Timestamp()
        due.FromNanoseconds(
            observation.capture_time.ToNanoseconds() + round(self._step_period_s * 1e9)
        )
        period = duration_pb2.Duration()
        period.FromNanoseconds(round(self._step_period_s * 1e9))
        actions = np.ascontiguousarray(targets, dtype="<f4").reshape(1, JOINT_DIM)
        return edge_pb2.GatewayToEdge(
            chunk=types_pb2.ActionChunk(
                session_id=session_id,
                answers_seq=observation.seq,
                first_step_time=due,
                step_period=period,
                actions=types_pb2.FloatArray(shape=list(actions.shape), data=actions.tobytes()),
                execute_from=0,
                execute_count=1,
                model_id=EXPERT_MODEL_ID,
            )
        )

    # ---- the gRPC methods -----------------------------------------------------------------

    def Session(  # noqa: N802 - gRPC method names are CamelCase
        self, request_iterator: Iterator[edge_pb2.EdgeToGateway], context: grpc.ServicerContext
    ) -> Iterator[edge_pb2.GatewayToEdge]:
        first = next(request_iterator, None)
        if first is None or first.WhichOneof("message") != "hello":
            context.abort(
                grpc.StatusCode.INVALID_ARGUMENT,
                "EdgeToGateway.hello must be the first message of a session stream",
            )
        hello = first.hello
        if not hello.session_id:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, "SessionHello.session_id is empty")
        LOG.info(
            "session %s of robot %s opened (episode %s, resumed after seq %d)",
            hello.session_id,
            hello.robot_id,
            hello.episode_id,
            hello.last_sent_seq,
        )
        yield edge_pb2.GatewayToEdge(
            accepted=edge_pb2.SessionAccepted(
                session_id=hello.session_id,
                n_obs_steps=EXPERT_N_OBS_STEPS,
                model_id=EXPERT_MODEL_ID,
            )
        )
        for message in request_iterator:
            kind = message.WhichOneof("message")
            if kind == "observation":
                yield self.answer(hello.session_id, message.observation)
            elif kind == "status":
                LOG.info(
                    "session %s: edge status %s %s",
                    hello.session_id,
                    edge_pb2.SafetyState.Name(message.status.safety),
                    message.status.message,
                )
            else:
                context.abort(
                    grpc.StatusCode.INVALID_ARGUMENT,
                    "EdgeToGateway.hello may only be the first message",
                )
        LOG.info("session %s closed", hello.session_id)

    def Reset(  # noqa: N802 - gRPC method names are CamelCase
        self, request: gateway_pb2.ResetRequest, context: grpc.ServicerContext
    ) -> gateway_pb2.ResetReply:
        with self._lock:
            self._script = None
        LOG.info("session %s reset: the next observation restarts the script", request.session_id)
        return gateway_pb2.ResetReply()

    def RegisterObject(  # noqa: N802 - gRPC method names are CamelCase
        self, request: pointcloud_pb2.RegisterObjectRequest, context: grpc.ServicerContext
    ) -> pointcloud_pb2.RegisterObjectReply:
        if self._pointcloud is None:
            return pointcloud_pb2.RegisterObjectReply(object_id=request.model.object_id)
        stub = pointcloud_pb2_grpc.PointCloudServiceStub(self._pointcloud)
        try:
            return stub.RegisterObject(request, timeout=REGISTER_TIMEOUT_S)
        except grpc.RpcError as err:
            context.abort(
                err.code(),
                f"point-cloud service {self._pointcloud_address}: RegisterObject"
                f" {request.model.object_id!r}: {err.details()}",
            )
        raise AssertionError("grpc's abort() returns only by raising")


def _step_error(seq: int, code: grpc.StatusCode, message: str) -> edge_pb2.GatewayToEdge:
    return edge_pb2.GatewayToEdge(
        error=edge_pb2.StepError(seq=seq, code=code.value[0], message=message)
    )


@dataclass
class RunningExpertGateway:
    server: grpc.Server
    service: ExpertGateway
    port: int

    def stop(self, grace_s: float = 1.0) -> None:
        self.server.stop(grace_s).wait(timeout=grace_s + 1.0)
        self.service.close()


def start_expert_gateway(
    loop: SimulationLoop, listen: str, pointcloud_address: str | None = None
) -> RunningExpertGateway:
    """Binds `listen` (port 0 picks a free one) and serves the expert on `loop`'s cell."""
    service = ExpertGateway(loop, pointcloud_address)
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=WORKERS),
        options=[("grpc.max_receive_message_length", MESSAGE_LIMIT_BYTES)],
    )
    gateway_pb2_grpc.add_GatewayServicer_to_server(service, server)
    port = server.add_insecure_port(listen)
    if port == 0:
        service.close()
        raise OSError(f"cannot listen on {listen}")
    server.start()
    return RunningExpertGateway(server, service, port)
