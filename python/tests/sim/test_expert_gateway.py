"""The scripted expert's Gateway over real gRPC, driven the way the edge agent drives it: a
hello, then observations; the cell it reads is served beside it in this process."""

import queue
from collections.abc import Iterator

import grpc
import numpy as np
import pytest
from google.protobuf import timestamp_pb2

import cordvip.sim  # noqa: F401 - sets the OpenGL back end before mujoco loads
from cordvip.sim.cli import EXIT_USAGE, main
from cordvip.sim.expert import SETTLE_STEPS
from cordvip.sim.expert_gateway import EXPERT_MODEL_ID, start_expert_gateway
from cordvip.sim.server import start_server
from cordvip.sim.tasks import CONTROL_PERIOD_S, TASKS
from cordvip.train.config import JOINT_DIM
from cordvip.v1 import (
    edge_pb2,
    gateway_pb2,
    gateway_pb2_grpc,
    pointcloud_pb2,
    sim_pb2,
    sim_pb2_grpc,
    types_pb2,
)

CALL_TIMEOUT_S = 30
CAPTURE_NS = 1_700_000_000 * 10**9


@pytest.fixture(scope="module")
def served():
    cell = start_server("127.0.0.1:0")
    expert = start_expert_gateway(cell.loop, "127.0.0.1:0")
    sim_channel = grpc.insecure_channel(f"127.0.0.1:{cell.port}")
    gateway_channel = grpc.insecure_channel(f"127.0.0.1:{expert.port}")
    yield (
        sim_pb2_grpc.SimulatedCellStub(sim_channel),
        gateway_pb2_grpc.GatewayStub(gateway_channel),
    )
    sim_channel.close()
    gateway_channel.close()
    expert.stop()
    cell.stop()


class Stream:
    """One Session stream: `send` a message, `receive` the next reply (with a deadline)."""

    def __init__(self, gateway: gateway_pb2_grpc.GatewayStub) -> None:
        self._outbound: queue.Queue = queue.Queue()
        self._replies = gateway.Session(self._requests(), timeout=CALL_TIMEOUT_S)

    def _requests(self) -> Iterator[edge_pb2.EdgeToGateway]:
        while (message := self._outbound.get(timeout=CALL_TIMEOUT_S)) is not None:
            yield message

    def send(self, message: edge_pb2.EdgeToGateway) -> None:
        self._outbound.put(message)

    def receive(self) -> edge_pb2.GatewayToEdge:
        return next(self._replies)

    def observe(self, seq: int, with_capture_time: bool = True) -> edge_pb2.GatewayToEdge:
        observation = types_pb2.Observation(session_id="s", seq=seq)
        if with_capture_time:
            observation.capture_time.CopyFrom(capture_time(seq))
        self.send(edge_pb2.EdgeToGateway(observation=observation))
        return self.receive()

    def close(self) -> None:
        self._outbound.put(None)


def capture_time(seq: int) -> timestamp_pb2.Timestamp:
    stamp = timestamp_pb2.Timestamp()
    stamp.FromNanoseconds(CAPTURE_NS + seq * round(CONTROL_PERIOD_S * 1e9))
    return stamp


def open_stream(gateway: gateway_pb2_grpc.GatewayStub) -> Stream:
    stream = Stream(gateway)
    stream.send(edge_pb2.EdgeToGateway(hello=edge_pb2.SessionHello(session_id="s")))
    reply = stream.receive()
    assert reply.WhichOneof("message") == "accepted"
    assert (reply.accepted.session_id, reply.accepted.n_obs_steps) == ("s", 1)
    assert reply.accepted.model_id == EXPERT_MODEL_ID
    return stream


def targets(reply: edge_pb2.GatewayToEdge) -> np.ndarray:
    assert reply.WhichOneof("message") == "chunk", reply
    chunk = reply.chunk
    assert list(chunk.actions.shape) == [1, JOINT_DIM]
    return np.frombuffer(chunk.actions.data, dtype="<f4")


def test_each_observation_gets_the_next_target_due_a_control_period_after_its_capture(served):
    sim, gateway = served
    reset = sim.Reset(sim_pb2.ResetCellRequest(task="pickplace", seed=0), timeout=CALL_TIMEOUT_S)
    start = np.array(reset.joint_state.position_rad)
    stream = open_stream(gateway)
    reply = stream.observe(1)
    chunk = reply.chunk
    assert (chunk.session_id, chunk.answers_seq) == ("s", 1)
    assert (chunk.execute_from, chunk.execute_count) == (0, 1)
    period_ns = round(CONTROL_PERIOD_S * 1e9)
    assert chunk.step_period.ToNanoseconds() == period_ns
    assert chunk.first_step_time.ToNanoseconds() == capture_time(1).ToNanoseconds() + period_ns
    first = targets(reply)
    # A small first move from home, inside the joint limits: absolute targets, not deltas.
    assert 0 < np.abs(first - start).max() < 0.5
    # The observation only clocks the expert: one without a capture time cannot be scheduled.
    error = stream.observe(2, with_capture_time=False)
    assert error.WhichOneof("message") == "error"
    assert error.error.seq == 2
    assert error.error.code == grpc.StatusCode.INVALID_ARGUMENT.value[0]
    assert "capture_time" in error.error.message
    # To the end of the script, the settling steps hold its last target, then a stop.
    answers, seq = [first], 3
    while (reply := stream.observe(seq)).WhichOneof("message") == "chunk":
        answers.append(targets(reply))
        seq += 1
    assert reply.WhichOneof("message") == "stop"
    assert "finished" in reply.stop.reason
    assert len(answers) < TASKS["pickplace"].max_steps
    for held in answers[-SETTLE_STEPS:]:
        np.testing.assert_array_equal(held, answers[-SETTLE_STEPS - 1])
    stream.close()


def test_the_script_restarts_on_a_new_cell_episode_and_on_gateway_reset(served):
    sim, gateway = served
    sim.Reset(sim_pb2.ResetCellRequest(task="pickplace", seed=1), timeout=CALL_TIMEOUT_S)
    stream = open_stream(gateway)
    first = targets(stream.observe(1))
    assert not np.array_equal(targets(stream.observe(2)), first)
    gateway.Reset(gateway_pb2.ResetRequest(session_id="s"), timeout=CALL_TIMEOUT_S)
    np.testing.assert_allclose(targets(stream.observe(3)), first, atol=1e-3)
    targets(stream.observe(4))
    sim.Reset(sim_pb2.ResetCellRequest(task="pickplace", seed=1), timeout=CALL_TIMEOUT_S)
    np.testing.assert_allclose(targets(stream.observe(5)), first, atol=1e-3)
    stream.close()


def test_a_stream_must_start_with_a_hello(served):
    _, gateway = served
    stream = Stream(gateway)
    stream.send(edge_pb2.EdgeToGateway(observation=types_pb2.Observation(seq=1)))
    with pytest.raises(grpc.RpcError) as raised:
        stream.receive()
    assert raised.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "hello" in raised.value.details()
    stream.close()


def test_register_object_is_acknowledged_without_a_point_cloud_service(served):
    _, gateway = served
    reply = gateway.RegisterObject(
        pointcloud_pb2.RegisterObjectRequest(model=types_pb2.ObjectModel(object_id="toy")),
        timeout=CALL_TIMEOUT_S,
    )
    assert reply.object_id == "toy"


def test_expert_pointcloud_needs_the_expert_gateway(capsys):
    assert main(["serve", "--expert-pointcloud", "127.0.0.1:1"]) == EXIT_USAGE
    assert "--expert-gateway" in capsys.readouterr().err
