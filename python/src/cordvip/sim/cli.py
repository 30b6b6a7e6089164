"""`cordvip-sim`: the simulated cell's commands.

cordvip-sim serve  [--listen 127.0.0.1:50060] [--real-time-factor 1.0]
                   [--expert-gateway 127.0.0.1:50050 [--expert-pointcloud 127.0.0.1:50051]]
cordvip-sim expert [--task pickplace|flipcup|all] [--seeds 40] [--first-seed 0]
                   [--aim-error=DX,DY,DZ] [--grasp-attempts 3]
cordvip-sim grasp-search [--rounds 2] [--candidates-per-round 12] [--out grasp-search.json]
cordvip-sim render --task flipcup --seed 0 --out look   # look-rgb.png, look-depth.png
                   [--expert-steps N] [--depth-noise-mm-per-m 5 --depth-dropout 0.02]
cordvip-sim make-bundle --task pickplace --demos 40 --out DIR [--preset small] [--steps 1000]
cordvip-sim eval --bundle NAME=DIR [--bundle ...] [--task pickplace] [--trials 10] [--seed 0]
                 [--out eval-results] [--object-points bowl=200]
cordvip-sim track-check [--task pickplace] [--trials 5] [--seed 100] [--out track-check]
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path

import grpc
import numpy as np

import cordvip.sim  # noqa: F401 - chooses the OpenGL back end before mujoco is imported
from cordvip.sim.cell import (
    CAMERA_TARGET_M,
    DEFAULT_CAMERA_EYE_M,
    DEFAULT_IMAGE_SIZE,
    Cell,
    camera_looking_at_workspace,
    depth_noise_rng,
)
from cordvip.sim.demos import (
    CARRY_PUSH_OFFSET_M,
    CARRY_PUSH_START_STEPS,
    CARRY_PUSHED_SEED_OFFSET,
    DEFAULT_STATIC_OBJECT_POINTS,
    OFFSET_HOLD_AIM_ERROR_M,
    OFFSET_HOLD_SEED_OFFSET,
    PUSH_OFFSET_M,
    PUSH_START_STEPS,
    PUSHED_SEED_OFFSET,
    RECORD_VIA,
    RECOVERY_AIM_ERROR_M,
    RECOVERY_SEED_OFFSET,
    DemoError,
)
from cordvip.sim.evaluate import (
    BLENDS,
    DEFAULT_OUT,
    DEFAULT_TRIALS,
    SIM_POSES,
    EvalError,
    EvalUsageError,
    bundle_arg,
    depth_noise_from_args,
    object_points_arg,
    options_from_args,
    resolve_binary,
    run_evaluation,
)
from cordvip.sim.expert import (
    ACTION_SOURCES,
    GRASP_ATTEMPTS,
    ArmInverseKinematics,
    Grasp,
    ScriptedExpert,
    observe,
    replay_targets,
    run_episode,
    step_towards,
)
from cordvip.sim.expert_gateway import start_expert_gateway
from cordvip.sim.grasp_search import SearchOptions, read_grasp, search, write_results
from cordvip.sim.server import DEFAULT_LISTEN, DEFAULT_REAL_TIME_FACTOR, start_server
from cordvip.sim.tasks import CONTROL_PERIOD_S, TASKS
from cordvip.sim.track_check import RESULTS_FILE as TRACK_RESULTS_FILE
from cordvip.sim.track_check import markdown_table as track_markdown
from cordvip.sim.track_check import run_track_check
from cordvip.train.config import METHODS, PRESETS
from cordvip.train.dataset.synthetic import ACTION_LOOKAHEAD_FRAMES
from cordvip.train.dataset.zarr_store import DatasetError
from cordvip.v1 import sim_pb2, sim_pb2_grpc

EXIT_USAGE = 64  # EX_USAGE: a bad flag, reported in one line
BINARY_HELP = "the cordvip binary (default: target/release/cordvip, else target/debug/cordvip)"


def image_size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from err
    if width <= 0 or height <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive size, got {text!r}")
    return width, height


def positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def non_negative_float(text: str) -> float:
    value = float(text)
    if not (np.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


def three_metres(text: str, names: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected {names} in metres, got {text!r}") from err
    if len(values) != 3 or not all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(f"expected three finite numbers {names}, got {text!r}")
    return values  # type: ignore[return-value]


def aim_error(text: str) -> tuple[float, float, float]:
    return three_metres(text, "DX,DY,DZ")


def grasp_file(text: str) -> Grasp:
    try:
        return read_grasp(Path(text))
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from err


GRASP_HELP = (
    "a grasp-search results file (its best finalist) or one grasp object in the same form:"
    " the grasp replaces the task's own (default: the expert's TOY_GRASP or CUP_GRASP)"
)


def camera_eye(text: str) -> tuple[float, float, float]:
    eye = three_metres(text, "X,Y,Z")
    if np.linalg.norm(np.subtract(eye, CAMERA_TARGET_M)) < 0.05:
        raise argparse.ArgumentTypeError(f"{text!r} is at the point the camera looks at")
    try:
        camera_looking_at_workspace(eye)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{text!r}: {err}") from err
    return eye


def dropout_fraction(text: str) -> float:
    value = float(text)
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1), got {text!r}")
    return value


def add_depth_noise_arguments(parser: argparse.ArgumentParser) -> None:
    """The simulated camera's sensor noise (see cordvip.sim.cell.DepthNoise); off by default."""
    parser.add_argument(
        "--depth-noise-mm-per-m",
        type=non_negative_float,
        default=0.0,
        metavar="MM",
        help="standard deviation of the per-pixel depth noise, in mm per metre of depth, as a"
        " time-of-flight camera's grows with range (default 0: exact depth)",
    )
    parser.add_argument(
        "--depth-dropout",
        type=dropout_fraction,
        default=0.0,
        metavar="FRACTION",
        help="fraction of the measured pixels that read as no measurement, drawn again each"
        " frame, as missed returns do (default 0)",
    )


CAMERA_EYE_HELP = (
    "camera position X,Y,Z in the robot base frame, metres; it looks at the workspace"
    f" ({','.join(f'{v:g}' for v in CAMERA_TARGET_M)}) from there"
    f" (default {','.join(f'{v:g}' for v in DEFAULT_CAMERA_EYE_M)}; write --camera-eye=X,Y,Z"
    " when X is negative)"
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cordvip-sim", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    size_help = (
        f"camera frame WIDTHxHEIGHT (default {DEFAULT_IMAGE_SIZE[0]}x{DEFAULT_IMAGE_SIZE[1]})"
    )

    serve = commands.add_parser("serve", help="serve the SimulatedCell gRPC API")
    serve.add_argument(
        "--listen", default=DEFAULT_LISTEN, help=f"host:port (default {DEFAULT_LISTEN})"
    )
    serve.add_argument(
        "--real-time-factor",
        type=positive_float,
        default=DEFAULT_REAL_TIME_FACTOR,
        help=f"sim seconds per wall second (default {DEFAULT_REAL_TIME_FACTOR})",
    )
    serve.add_argument("--image-size", type=image_size, default=DEFAULT_IMAGE_SIZE, help=size_help)
    serve.add_argument(
        "--camera-eye",
        type=camera_eye,
        default=DEFAULT_CAMERA_EYE_M,
        metavar="X,Y,Z",
        help=CAMERA_EYE_HELP,
    )
    serve.add_argument(
        "--expert-gateway",
        metavar="HOST:PORT",
        help="also serve the scripted expert as a cordvip.v1.Gateway here, for `cordvip edge"
        " --gateway` to record demonstrations through (the agent must observe at the cell's"
        " control rate: --rate-hz 5 at real-time factor 1)",
    )
    serve.add_argument(
        "--expert-pointcloud",
        metavar="HOST:PORT",
        help="point-cloud service the expert gateway forwards RegisterObject to, as the"
        " gateway does: the one the agent's --pointcloud fills recordings with",
    )
    add_depth_noise_arguments(serve)

    expert = commands.add_parser("expert", help="run the scripted expert, print its success rate")
    expert.add_argument("--task", choices=[*TASKS, "all"], default="all")
    expert.add_argument("--seeds", type=int, default=40, help="episodes per task (default 40)")
    expert.add_argument("--first-seed", type=int, default=0)
    expert.add_argument(
        "--aim-error",
        type=aim_error,
        default=(0.0, 0.0, 0.0),
        metavar="DX,DY,DZ",
        help="show the expert's first grasp every object this far (m, base frame) from where"
        " it is, as a pose estimate that far off would; with --grasp-attempts 1, how large a"
        " miss its grasp tolerates (default 0,0,0; write --aim-error=DX,DY,DZ when DX is"
        " negative)",
    )
    expert.add_argument(
        "--grasp-attempts",
        type=positive_int,
        default=GRASP_ATTEMPTS,
        help=f"PickPlace grasps before the expert gives up (default {GRASP_ATTEMPTS})",
    )
    expert.add_argument("--grasp", type=grasp_file, metavar="FILE", help=GRASP_HELP)
    expert.add_argument(
        "--replay-labels",
        action="store_true",
        help="also replay each episode's action labels, from every --action-source of"
        " make-bundle, open loop from the episode's start as a policy that imitated them"
        f" exactly would (measured: the state {ACTION_LOOKAHEAD_FRAMES} frames on), and print"
        " whether each succeeds",
    )

    render = commands.add_parser(
        "render", help="save one RGB and one depth PNG of a task's episode, at its start or later"
    )
    render.add_argument("--task", choices=list(TASKS), default="pickplace")
    render.add_argument("--seed", type=int, default=0)
    render.add_argument("--out", type=Path, default=Path("cell"), help="file prefix (default cell)")
    render.add_argument("--image-size", type=image_size, default=DEFAULT_IMAGE_SIZE, help=size_help)
    render.add_argument(
        "--camera-eye",
        type=camera_eye,
        default=DEFAULT_CAMERA_EYE_M,
        metavar="X,Y,Z",
        help=CAMERA_EYE_HELP,
    )
    render.add_argument(
        "--expert-steps",
        type=non_negative_int,
        default=0,
        metavar="N",
        help="control steps the scripted expert plays before the frame is taken, to see what a"
        " camera sees of the arm and objects mid-episode (default 0: the episode's start)",
    )
    render.add_argument("--grasp", type=grasp_file, metavar="FILE", help=GRASP_HELP)
    add_depth_noise_arguments(render)

    bench = commands.add_parser("bench", help="time physics steps and renders, print figures")
    bench.add_argument("--image-size", type=image_size, default=DEFAULT_IMAGE_SIZE, help=size_help)
    bench.add_argument("--frames", type=int, default=50, help="renders timed per kind (default 50)")
    add_grasp_search_parser(commands)
    add_make_bundle_parser(commands)
    add_eval_parser(commands)

    check = commands.add_parser(
        "track-check",
        help="the pose tracker on the cell's rendered depth along expert episodes, against"
        " ground truth; prints a table, writes track-check.json",
    )
    check.add_argument("--task", choices=sorted(TASKS), default="pickplace")
    check.add_argument(
        "--trials", type=positive_int, default=5, help="episodes, one seed each (default 5)"
    )
    check.add_argument("--seed", type=int, default=100, help="first seed (default 100)")
    check.add_argument(
        "--out", type=Path, default=Path("track-check"), help="results folder (default track-check)"
    )
    check.add_argument(
        "--camera-eye",
        type=camera_eye,
        default=DEFAULT_CAMERA_EYE_M,
        metavar="X,Y,Z",
        help=CAMERA_EYE_HELP,
    )
    check.add_argument(
        "--binary",
        type=Path,
        help=BINARY_HELP,
    )
    add_depth_noise_arguments(check)
    return parser


def positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def positive_int_list(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected e.g. 512,256, got {text!r}") from err
    if not values or min(values) <= 0:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def add_grasp_search_parser(commands: argparse._SubParsersAction) -> None:
    defaults = SearchOptions()
    search = commands.add_parser(
        "grasp-search",
        help="random search for a PickPlace grasp that holds when the hand closes off its aim;"
        " prints each round's best, writes every candidate's score as JSON",
    )
    counts = {
        "rounds": "rounds of candidates, each around the best so far",
        "candidates-per-round": "candidate grasps per round",
        "trials": "expert episodes per candidate, one aim error and seed each",
        "finalists": "best candidates scored again on new seeds",
        "final-trials": "expert episodes per finalist",
        "workers": "episodes run at once, one process each",
    }
    for flag, text in counts.items():
        default = getattr(defaults, flag.replace("-", "_"))
        search.add_argument(
            f"--{flag}", type=positive_int, default=default, help=f"{text} (default {default})"
        )
    search.add_argument(
        "--first-seed",
        type=non_negative_int,
        default=defaults.first_seed,
        help=f"first seed of the rounds' trials; the finalists' follow (default"
        f" {defaults.first_seed})",
    )
    search.add_argument(
        "--rng-seed", type=int, default=defaults.rng_seed, help="seeds the candidates (default 0)"
    )
    search.add_argument(
        "--out",
        type=Path,
        default=Path("grasp-search.json"),
        help="results file (default grasp-search.json)",
    )


def grasp_search(args: argparse.Namespace) -> int:
    # Every field of SearchOptions is a flag of the same name.
    options = SearchOptions(**{f.name: getattr(args, f.name) for f in fields(SearchOptions)})
    started = time.perf_counter()
    ranked, finalists = search(options, report=lambda line: print(line, flush=True))
    write_results(args.out, options, ranked, finalists)
    best = finalists[0]
    print(
        f"best: point_in_palm_m={best.grasp.point_in_palm_m.round(4).tolist()}"
        f" closed_hand_rad={best.grasp.closed_hand_rad.round(3).tolist()}"
        f" ({best.successes}/{best.trials} on new seeds; {time.perf_counter() - started:.0f} s,"
        f" all scores in {args.out})",
        flush=True,
    )
    return 0


def add_make_bundle_parser(commands: argparse._SubParsersAction) -> None:
    bundle = commands.add_parser(
        "make-bundle",
        help="record demos, build the dataset, pretrain, train and export a model bundle",
        description="Writes OUT/{data.zarr, pretrain/, train/, bundle/, make-bundle.json}.",
    )
    bundle.add_argument("--task", choices=list(TASKS), default="pickplace")
    bundle.add_argument("--demos", type=positive_int, required=True, help="successful episodes")
    bundle.add_argument("--out", type=Path, required=True, help="a new (or empty) folder")
    bundle.add_argument("--first-seed", type=int, default=0, help="first episode seed (default 0)")
    bundle.add_argument(
        "--recovery-demos",
        type=int,
        default=0,
        help="also this many PickPlace demonstrations recorded from a missed first grasp on"
        f" (its aim {RECOVERY_AIM_ERROR_M[0]:g}-{RECOVERY_AIM_ERROR_M[1]:g} m off), on seeds"
        f" from the first seed + {RECOVERY_SEED_OFFSET} (default 0)",
    )
    bundle.add_argument(
        "--pushed-demos",
        type=int,
        default=0,
        help="also this many demonstrations recorded from a push of the arm off the expert's"
        f" path on ({PUSH_OFFSET_M[0]:g}-{PUSH_OFFSET_M[1]:g} m, horizontal, from a step in"
        f" {PUSH_START_STEPS[0]}-{PUSH_START_STEPS[1]}), as the expert brings it back, on seeds"
        f" from the first seed + {PUSHED_SEED_OFFSET} (default 0)",
    )
    bundle.add_argument(
        "--carry-pushed-demos",
        type=int,
        default=0,
        help="also this many PickPlace demonstrations recorded from a push of the arm on its way"
        f" to the bowl ({CARRY_PUSH_OFFSET_M[0]:g}-{CARRY_PUSH_OFFSET_M[1]:g} m, horizontal,"
        f" from step {CARRY_PUSH_START_STEPS[0]}-{CARRY_PUSH_START_STEPS[1]} of the carry), as"
        " the expert brings the toy back over the bowl before letting go, on seeds from the"
        f" first seed + {CARRY_PUSHED_SEED_OFFSET} (default 0)",
    )
    bundle.add_argument(
        "--offset-hold-demos",
        type=int,
        default=0,
        help="also this many PickPlace demonstrations of the carry to the bowl with the toy held"
        f" off-centre: the first grasp aimed {OFFSET_HOLD_AIM_ERROR_M[0]:g}-"
        f"{OFFSET_HOLD_AIM_ERROR_M[1]:g} m off and held, kept from the carry on, on seeds from"
        f" the first seed + {OFFSET_HOLD_SEED_OFFSET} (default 0)",
    )
    bundle.add_argument(
        "--grasp",
        type=grasp_file,
        metavar="FILE",
        help=f"{GRASP_HELP}; the expert grasps with it in every demonstration (in-process"
        " recording only)",
    )
    bundle.add_argument(
        "--action-lookahead-frames",
        type=int,
        default=ACTION_LOOKAHEAD_FRAMES,
        metavar="K",
        help="each frame's action is the measured joint state K frames on (default"
        f" {ACTION_LOOKAHEAD_FRAMES}, the authors'; in-process recording only)",
    )
    bundle.add_argument(
        "--action-source",
        choices=ACTION_SOURCES,
        default=ACTION_SOURCES[0],
        help="measured (default, the authors' rule): each frame's action is the measured joint"
        " state --action-lookahead-frames on; commanded: the targets the expert sent at that"
        " frame, which keep a closed hand squeezing (through the agent: the target it sent at"
        " the next frame)",
    )
    bundle.add_argument(
        "--record-via",
        choices=RECORD_VIA,
        default=RECORD_VIA[0],
        help="in-process (default): the expert plays a cell in this process; edge: through the"
        " edge agent's recording path (`cordvip edge --record` against the expert gateway),"
        " whose episodes end at the cell's first success; no scene clouds",
    )
    bundle.add_argument("--preset", choices=PRESETS, default="small")
    bundle.add_argument("--method", choices=METHODS, default="cordvip")
    bundle.add_argument(
        "--cordvip",
        type=Path,
        help=BINARY_HELP,
    )
    bundle.add_argument("--no-progress", action="store_true", help="no training progress bars")
    clouds = bundle.add_argument_group("clouds")
    clouds.add_argument(
        "--hand-sampling-mode", choices=("fps", "fixed"), default="fps", help="(default fps)"
    )
    clouds.add_argument(
        "--static-object-points",
        type=positive_int,
        default=DEFAULT_STATIC_OBJECT_POINTS,
        help="points of a two-object task's static object"
        f" (default {DEFAULT_STATIC_OBJECT_POINTS})",
    )
    clouds.add_argument(
        "--scene-clouds", action="store_true", help="also scene clouds (always for --method dp3)"
    )
    steps = bundle.add_argument_group("steps (default: the preset's)")
    steps.add_argument("--steps", type=positive_int, help="optimizer steps of each stage")
    steps.add_argument("--pretrain-steps", type=positive_int)
    steps.add_argument("--train-steps", type=positive_int)
    sizes = bundle.add_argument_group("sizes, as cordvip-train's (default: the preset's)")
    sizes.add_argument("--points", type=positive_int, help="points per cloud, all clouds")
    for name in ("hand-points", "object-points", "scene-points", "pointnet-dim",
                 "state-embed-dim", "attention-ff-dim", "n-action-steps"):  # fmt: skip
        sizes.add_argument(f"--{name}", type=positive_int)
    sizes.add_argument("--contact-head-hidden", type=positive_int_list, help="e.g. 2048,1024,1024")
    sizes.add_argument("--coordination-head-hidden", type=positive_int_list, help="e.g. 512,256,64")
    sizes.add_argument(
        "--down-dims", type=positive_int_list, dest="unet_down_dims", help="e.g. 512,1024,2048"
    )
    optim = bundle.add_argument_group("optimisation, as cordvip-train's (default: the preset's)")
    optim.add_argument("--batch-size", type=positive_int, help="of each stage")
    optim.add_argument("--pretrain-batch-size", type=positive_int)
    optim.add_argument("--train-batch-size", type=positive_int)
    optim.add_argument("--lr", type=positive_float)
    optim.add_argument("--warmup-steps", type=int)
    optim.add_argument("--checkpoint-every", type=positive_int)
    optim.add_argument("--val-ratio", type=float)
    optim.add_argument("--seed", type=int, help="training seed (default: the authors' 42)")
    optim.add_argument("--device", help="cpu (default) or cuda")
    optim.add_argument("--threads", type=positive_int, help="torch threads (default: one a core)")
    optim.add_argument(
        "--freeze-frame-encoder",
        action="store_true",
        help="policy training keeps the pretrained PointNets (cordvip-train's flag); a method"
        " without pretraining trains them first in a warm-up policy stage of the pretraining's"
        " steps and batch size",
    )


def add_eval_parser(commands: argparse._SubParsersAction) -> None:
    evaluation = commands.add_parser(
        "eval",
        help="closed-loop evaluation of bundles through the served stack and the simulated cell",
        description="Per bundle, starts cordvip serve pointcloud/encoder/policy/gateway on free"
        " loopback ports and runs `cordvip edge --drivers sim` once per trial; trial i uses seed"
        " SEED+i for every method. Writes OUT/{results.json, results.md, success.png,"
        " latency.png} (the plots need matplotlib), OUT/reports/ and OUT/logs/.",
    )
    evaluation.add_argument(
        "--bundle",
        type=bundle_arg,
        action="append",
        required=True,
        metavar="NAME=DIR",
        help="a method's name and its bundle folder (repeatable)",
    )
    evaluation.add_argument(
        "--task",
        choices=list(TASKS),
        action="append",
        help="a task to run every bundle on (repeatable; default: the task each bundle's"
        " make-bundle.json records)",
    )
    evaluation.add_argument(
        "--trials",
        type=positive_int,
        default=DEFAULT_TRIALS,
        help=f"trials per method and task (default {DEFAULT_TRIALS})",
    )
    evaluation.add_argument(
        "--seed", type=int, default=0, help="seed of the first trial (default 0)"
    )
    evaluation.add_argument(
        "--out", type=Path, default=DEFAULT_OUT, help=f"results folder (default {DEFAULT_OUT})"
    )
    evaluation.add_argument(
        "--max-steps",
        type=positive_int,
        help="end each trial after at most this many steps (default: the task's own budget)",
    )
    evaluation.add_argument(
        "--binary",
        type=Path,
        help=BINARY_HELP,
    )
    evaluation.add_argument(
        "--object-points",
        type=object_points_arg,
        action="append",
        metavar="NAME=N",
        help="passed to every gateway (repeatable; default: the split each bundle's"
        " make-bundle.json records)",
    )
    evaluation.add_argument(
        "--camera-eye",
        type=camera_eye,
        default=DEFAULT_CAMERA_EYE_M,
        metavar="X,Y,Z",
        help=CAMERA_EYE_HELP + "; the viewpoint experiment moves it away from where the"
        " demonstrations were recorded",
    )
    add_depth_noise_arguments(evaluation)
    evaluation.add_argument(
        "--sim-poses",
        choices=SIM_POSES,
        default="ground-truth",
        help="object poses: the cell's ground truth with every observation (default), or"
        " tracked: ground truth with the first only, then the pose tracker (started with the"
        " stack) follows the objects in the rendered depth, as on the real cell",
    )
    evaluation.add_argument(
        "--blend",
        choices=BLENDS,
        default=BLENDS[0],
        help="the edge agent's --blend: average (default: temporal ensembling of the chunks"
        " that overlap), latest (the newest chunk wins on arrival) or commit (each chunk runs to"
        " its end, as the authors' runner executes all of one inference's actions)",
    )
    evaluation.add_argument(
        "--action-delay-steps",
        type=non_negative_int,
        default=0,
        metavar="N",
        help="the edge agent's --action-delay-steps: control periods by which every action step"
        " is due later than the gateway plans it (default 0, the authors' runner, which"
        " commands each target at once; 2 plays the authors' two-frame action at the"
        " demonstrations' pace on the simulated cell, whose arm reaches a target within a"
        " period)",
    )
    evaluation.add_argument(
        "--ddim-steps",
        type=positive_int,
        default=None,
        metavar="N",
        help="DDIM steps per prediction in the policy service (its --ddim-steps; default: the"
        " bundle's scheduler.num_inference_steps)",
    )
    evaluation.add_argument(
        "--noise-scale",
        type=non_negative_float,
        default=None,
        metavar="S",
        help="standard deviation of the policy service's initial noise (its --noise-scale;"
        " default: its own, 1, the trained process; 0 gives one chunk per observation)",
    )
    evaluation.add_argument(
        "--record-trials",
        action="store_true",
        help="record every trial as the edge records demonstrations (joint states, actions, the"
        " first object's pose) into OUT/recordings/METHOD/TASK.zarr, one episode per seed",
    )


def serve(args: argparse.Namespace) -> int:
    if args.expert_pointcloud and not args.expert_gateway:
        print("cordvip-sim serve: --expert-pointcloud needs --expert-gateway", file=sys.stderr)
        return EXIT_USAGE
    try:
        running = start_server(
            args.listen,
            args.real_time_factor,
            args.image_size,
            camera_looking_at_workspace(args.camera_eye),
            depth_noise_from_args(args),
        )
    except (OSError, RuntimeError) as err:
        print(f"cordvip-sim serve: --listen {args.listen}: {err}", file=sys.stderr)
        return EXIT_USAGE
    expert = None
    if args.expert_gateway:
        try:
            expert = start_expert_gateway(running.loop, args.expert_gateway, args.expert_pointcloud)
        except (OSError, RuntimeError) as err:
            running.stop()
            print(
                f"cordvip-sim serve: --expert-gateway {args.expert_gateway}: {err}",
                file=sys.stderr,
            )
            return EXIT_USAGE
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    print(f"SimulatedCell listening on port {running.port}", flush=True)
    if expert is not None:
        print(f"scripted expert Gateway listening on port {expert.port}", flush=True)
    stop.wait()
    if expert is not None:
        expert.stop()
    running.stop()
    return 0


def expert(args: argparse.Namespace) -> int:
    if args.seeds <= 0:
        print("cordvip-sim expert: --seeds must be positive", file=sys.stderr)
        return EXIT_USAGE
    ik = ArmInverseKinematics()
    for task in TASKS if args.task == "all" else [args.task]:
        successes, started = 0, time.perf_counter()
        replayed_successes = dict.fromkeys(ACTION_SOURCES, 0)
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            episode = run_episode(
                task,
                seed,
                ik,
                aim_error_m=np.asarray(args.aim_error),
                grasp_attempts=args.grasp_attempts,
                grasp=args.grasp,
            )
            successes += episode.success
            measures = " ".join(f"{k}={v:.3f}" for k, v in episode.measures.items())
            verdict = "success" if episode.success else "FAILURE"
            misses = len(episode.missed_grasps_at)
            print(
                f"{task} seed {seed}: {verdict} in {episode.steps} steps, {misses} missed"
                f" grasp{'' if misses == 1 else 's'}  {measures}",
                flush=True,
            )
            if args.replay_labels:
                verdicts = []
                for source in ACTION_SOURCES:
                    outcome = replay_targets(task, seed, episode.action_labels(source))
                    replayed_successes[source] += outcome.success
                    verdicts.append(f"{source} {'success' if outcome.success else 'FAILURE'}")
                print(f"  its labels replayed: {', '.join(verdicts)}", flush=True)
        elapsed = time.perf_counter() - started
        print(
            f"{task}: {successes}/{args.seeds} = {successes / args.seeds:.1%} success"
            f" (seeds {args.first_seed}..{args.first_seed + args.seeds - 1}, {elapsed:.0f} s)",
            flush=True,
        )
        if args.replay_labels:
            for source, count in replayed_successes.items():
                print(f"{task}: {source} labels replayed: {count}/{args.seeds}", flush=True)
    return 0


def render(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot

    task = TASKS[args.task]()
    cell = Cell(
        task.objects,
        camera_in_base=camera_looking_at_workspace(args.camera_eye),
        image_size=args.image_size,
    )
    try:
        task.reset(cell, args.seed)
        expert = ScriptedExpert(task, grasp=args.grasp)
        substeps = round(CONTROL_PERIOD_S / cell.model.opt.timestep)
        targets, played = cell.target(), 0
        while played < args.expert_steps and (action := expert.act(observe(cell))) is not None:
            step_towards(cell, targets, action, substeps)
            targets, played = action, played + 1
        depth, color = cell.render(with_color=True)
    finally:
        cell.close()
    depth = depth_noise_from_args(args).apply(depth, depth_noise_rng(args.seed))
    rgb_path = args.out.with_name(args.out.name + "-rgb.png")
    depth_path = args.out.with_name(args.out.name + "-depth.png")
    pyplot.imsave(rgb_path, color)
    pyplot.imsave(depth_path, depth, cmap="viridis")
    ended = " (the expert's episode ended there)" if played < args.expert_steps else ""
    print(f"wrote {rgb_path} and {depth_path} after {played} expert steps{ended}")
    return 0


def bench(args: argparse.Namespace) -> int:
    """Physics steps per second while the expert works (contacts included) and render times."""
    if args.frames <= 0:
        print("cordvip-sim bench: --frames must be positive", file=sys.stderr)
        return EXIT_USAGE
    ik = ArmInverseKinematics()
    for name, task_type in TASKS.items():
        task = task_type()
        cell = Cell(task.objects, image_size=args.image_size)
        task.reset(cell, 0)
        expert = ScriptedExpert(task, ik)
        substeps = round(CONTROL_PERIOD_S / cell.model.opt.timestep)
        stepping_s, steps, render_ms = 0.0, 0, {"depth": [], "depth+rgb": []}
        cell.render(with_color=True)  # the first render creates the OpenGL context
        while (action := expert.act(observe(cell))) is not None:
            cell.command(action)
            started = time.perf_counter()
            cell.step(substeps)
            stepping_s += time.perf_counter() - started
            steps += substeps
            kind = "depth" if steps // substeps % 2 else "depth+rgb"
            if len(render_ms[kind]) < args.frames:
                started = time.perf_counter()
                cell.render(with_color=kind == "depth+rgb")
                render_ms[kind].append(1e3 * (time.perf_counter() - started))
        cell.close()
        width, height = args.image_size
        print(
            f"{name}: {steps / stepping_s:,.0f} physics steps/s over {steps} steps"
            f" ({steps * cell.model.opt.timestep / stepping_s:.1f}x real time)"
        )
        for kind, times in render_ms.items():
            print(
                f"{name}: render {kind} {width}x{height}: median {np.median(times):.1f} ms,"
                f" p90 {np.percentile(times, 90):.1f} ms over {len(times)} frames"
            )
    bench_served(args)
    return 0


def bench_served(args: argparse.Namespace) -> None:
    """Round trips through the gRPC server on loopback while its physics runs in real time."""
    running = start_server("127.0.0.1:0", DEFAULT_REAL_TIME_FACTOR, args.image_size)
    try:
        with grpc.insecure_channel(f"127.0.0.1:{running.port}") as channel:
            stub = sim_pb2_grpc.SimulatedCellStub(channel)
            home = stub.Reset(sim_pb2.ResetCellRequest(task="pickplace"), timeout=60)
            targets = list(home.joint_state.position_rad)
            wall_start = time.perf_counter()
            sim_start = stub.ReadJoints(sim_pb2.ReadJointsRequest(), timeout=10).episode_time_s
            calls = {
                "ReadJoints": lambda: stub.ReadJoints(sim_pb2.ReadJointsRequest(), timeout=10),
                "CommandJoints": lambda: stub.CommandJoints(
                    sim_pb2.CommandJointsRequest(target_rad=targets), timeout=10
                ),
                "Capture depth": lambda: stub.Capture(sim_pb2.CaptureRequest(), timeout=10),
                "Capture depth+rgb": lambda: stub.Capture(
                    sim_pb2.CaptureRequest(with_color=True), timeout=10
                ),
            }
            for name, call in calls.items():
                times = []
                for _ in range(5 * args.frames if name.endswith("Joints") else args.frames):
                    started = time.perf_counter()
                    call()
                    times.append(1e3 * (time.perf_counter() - started))
                print(
                    f"served: {name}: median {np.median(times):.2f} ms,"
                    f" p90 {np.percentile(times, 90):.2f} ms over {len(times)} calls"
                )
            sim_end = stub.ReadJoints(sim_pb2.ReadJointsRequest(), timeout=10).episode_time_s
            wall_s = time.perf_counter() - wall_start
            print(
                f"served: sim clock advanced {sim_end - sim_start:.2f} s in {wall_s:.2f} s wall"
                f" (real-time factor {DEFAULT_REAL_TIME_FACTOR} asked)"
            )
    finally:
        running.stop()


def make_bundle(args: argparse.Namespace, argv: list[str]) -> int:
    # Imported here: training pulls in torch, which the other commands never need.
    from cordvip.sim.make_bundle import BundleOptions
    from cordvip.sim.make_bundle import make_bundle as run
    from cordvip.train.cli import MODEL_FLAGS, TRAIN_FLAGS
    from cordvip.train.export import BundleError

    options = BundleOptions(
        task=args.task,
        demos=args.demos,
        out=args.out,
        first_seed=args.first_seed,
        recovery_demos=args.recovery_demos,
        pushed_demos=args.pushed_demos,
        carry_pushed_demos=args.carry_pushed_demos,
        offset_hold_demos=args.offset_hold_demos,
        grasp=args.grasp,
        action_lookahead_frames=args.action_lookahead_frames,
        action_source=args.action_source,
        record_via=args.record_via,
        preset=args.preset,
        method=args.method,
        pretrain_steps=args.pretrain_steps or args.steps,
        train_steps=args.train_steps or args.steps,
        sizes={name: getattr(args, name) for name in MODEL_FLAGS},
        optimisation={name: getattr(args, name) for name in TRAIN_FLAGS if name != "steps"},
        pretrain_batch_size=args.pretrain_batch_size,
        train_batch_size=args.train_batch_size,
        freeze_frame_encoder=args.freeze_frame_encoder,
        points=args.points,
        static_object_points=args.static_object_points,
        hand_sampling_mode=args.hand_sampling_mode,
        scene_clouds=args.scene_clouds,
        cordvip=args.cordvip,
        threads=args.threads,
        progress=not args.no_progress,
    )
    try:
        run(options, argv, log=lambda line: print(line, flush=True))
    except (DemoError, DatasetError, BundleError, ValueError) as err:
        print(f"cordvip-sim make-bundle: {err}", file=sys.stderr)
        return EXIT_USAGE
    return 0


def evaluate(args: argparse.Namespace) -> int:
    try:
        run_evaluation(options_from_args(args), log=lambda line: print(line, flush=True))
    except EvalUsageError as err:
        print(f"cordvip-sim eval: {err}", file=sys.stderr)
        return EXIT_USAGE
    except EvalError as err:
        print(f"cordvip-sim eval: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(
            "cordvip-sim eval: interrupted; the processes it started are stopped", file=sys.stderr
        )
        return 130
    return 0


def track_check(args: argparse.Namespace) -> int:
    try:
        rows = run_track_check(
            resolve_binary(args.binary),
            args.task,
            range(args.seed, args.seed + args.trials),
            args.camera_eye,
            args.out,
            depth_noise=depth_noise_from_args(args),
            log=lambda line: print(line, flush=True),
        )
    except EvalUsageError as err:
        print(f"cordvip-sim track-check: {err}", file=sys.stderr)
        return EXIT_USAGE
    except (EvalError, grpc.RpcError) as err:
        print(f"cordvip-sim track-check: {err}", file=sys.stderr)
        return 1
    print(track_markdown(rows))
    print(f"wrote {args.out / TRACK_RESULTS_FILE}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    if args.command == "make-bundle":
        return make_bundle(args, argv)
    commands = {
        "serve": serve,
        "expert": expert,
        "render": render,
        "bench": bench,
        "eval": evaluate,
        "track-check": track_check,
        "grasp-search": grasp_search,
    }
    return commands[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
