"""`cordvip-sim`: expert, render and serve as a user runs them."""

import select
import signal
import subprocess
import sys
from pathlib import Path

import grpc
import pytest

from cordvip.sim.cli import EXIT_USAGE, main
from cordvip.v1 import sim_pb2, sim_pb2_grpc


def test_expert_prints_the_success_rate(capsys):
    assert main(["expert", "--task", "flipcup", "--seeds", "1", "--first-seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "flipcup seed 3: success" in out
    assert "flipcup: 1/1 = 100.0% success" in out


def test_expert_replays_each_source_of_action_labels(capsys):
    argv = ["expert", "--task", "flipcup", "--seeds", "1", "--replay-labels"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "  its labels replayed: measured FAILURE, commanded success\n" in out
    assert "flipcup: measured labels replayed: 0/1" in out
    assert "flipcup: commanded labels replayed: 1/1" in out


def test_expert_aims_off_by_the_aim_error(capsys):
    argv = ["expert", "--task", "pickplace", "--seeds", "1", "--first-seed", "1"]
    assert main([*argv, "--aim-error=0.04,0,0", "--grasp-attempts", "1"]) == 0
    out = capsys.readouterr().out
    assert "pickplace seed 1: FAILURE" in out
    assert "1 missed grasp " in out
    assert "pickplace: 0/1 = 0.0% success" in out
    # With the default attempts the second grasp, at the true pose, holds.
    assert main([*argv, "--aim-error=0.04,0,0"]) == 0
    out = capsys.readouterr().out
    assert "pickplace seed 1: success" in out
    assert "1 missed grasp " in out


def test_render_writes_both_images(tmp_path: Path):
    assert main(["render", "--task", "pickplace", "--out", str(tmp_path / "look")]) == 0
    for suffix in ("-rgb.png", "-depth.png"):
        assert (tmp_path / f"look{suffix}").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_render_can_show_the_episode_later_with_a_noisy_camera(tmp_path: Path, capsys):
    argv = ["render", "--task", "pickplace", "--out", str(tmp_path / "later"), "--expert-steps"]
    assert main([*argv, "12", "--depth-noise-mm-per-m", "5", "--depth-dropout", "0.02"]) == 0
    assert "after 12 expert steps\n" in capsys.readouterr().out
    assert (tmp_path / "later-depth.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # More steps than the expert's episode: the frame is its last.
    assert main([*argv, "100000"]) == 0
    assert "(the expert's episode ended there)" in capsys.readouterr().out


def test_bad_flags_are_refused(capsys):
    assert main(["expert", "--seeds", "0"]) == EXIT_USAGE
    with pytest.raises(SystemExit):
        main(["render", "--image-size", "0x3"])
    assert "positive" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["expert", "--aim-error=0.01,0"])
    assert "three finite numbers DX,DY,DZ" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["expert", "--grasp-attempts", "0"])
    assert "positive" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["render", "--depth-dropout", "1.5"])
    assert "--depth-dropout: expected a fraction in [0, 1)" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["serve", "--depth-noise-mm-per-m", "nan"])
    assert "--depth-noise-mm-per-m" in capsys.readouterr().err


def test_serve_answers_and_stops_on_sigterm():
    process = subprocess.Popen(
        [sys.executable, "-m", "cordvip.sim.cli", "serve", "--listen", "127.0.0.1:0"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        ready, _, _ = select.select([process.stdout], [], [], 60)
        assert ready, "the server printed nothing within 60 s"
        line = process.stdout.readline()
        assert "listening on port" in line, line
        port = int(line.rsplit(" ", 1)[1])
        with grpc.insecure_channel(f"127.0.0.1:{port}") as channel:
            stub = sim_pb2_grpc.SimulatedCellStub(channel)
            description = stub.Describe(sim_pb2.DescribeCellRequest(), timeout=20)
            assert len(description.joint_names) == 22
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=20) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=20)


def test_bench_prints_its_figures(capsys):
    assert main(["bench", "--frames", "2"]) == 0
    out = capsys.readouterr().out
    for task in ("pickplace", "flipcup"):
        assert f"{task}: " in out
        assert "physics steps/s" in out
        assert f"{task}: render depth+rgb 320x240" in out
    assert "served: Capture depth" in out
