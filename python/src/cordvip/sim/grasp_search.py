"""A random search for a PickPlace grasp that still holds when the hand closes off its aim.

A policy trained on the expert's demonstrations closes the hand within about a centimetre of
where the expert would, and the grasp it copies has to hold there. TOY_GRASP holds on every
nominal seed, but only 0-7 times in 20 when the hand closes 0.3-0.6 cm away from the robot
and 0.3-0.8 cm high at once (BENCHMARKS.md). So a candidate grasp is scored by how many
expert episodes succeed with it, one grasp each, over trials that pair a seed with an aim
error from `AIM_ERRORS_M`, the region a learnt policy's grasp point scatters over.

A candidate perturbs the best grasp so far: the grasp point in the palm frame, one curl for
the three fingers' MCP, PIP and DIP joints (the synergy the expert closes them with), and the
four thumb joints. The search is plain random search in rounds, each round around the best of
the last, then the finalists are scored again on seeds none of them was chosen on. Scores
are counts over the same trials for every candidate of a stage, so they compare directly.
No library fits here: the score is an episode of this cell's own scripted expert, and the
ten parameters are few enough that random search needs no model of them.

What the score leaves out: how a learnt policy moves while the hand closes. The best grasp of
the run in BENCHMARKS.md held 94 of 96 aimed-off trials where TOY_GRASP held 73, yet a
policy trained on its demonstrations succeeded less often closed loop than one trained on
TOY_GRASP's; with pushed demonstrations (which correct the policy's approach) it made the
shipped bundle. `read_grasp` hands a search's best grasp (or one written by hand in the same
form, as assets/grasps/toy-searched.json) to `cordvip-sim expert --grasp` and
`make-bundle --grasp`.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cordvip.sim.cell import ROBOT_URDF, JointLimits, read_joint_limits
from cordvip.sim.expert import TOY_GRASP, ArmInverseKinematics, Grasp, run_episode
from cordvip.train.config import HAND_JOINTS

# Aim errors (m, base frame) a trial shows the expert's one grasp: the grasp points of the
# closed-loop rollouts measured in BENCHMARKS.md land within about a centimetre short of the
# toy in x, 0.6 cm either side in y, and up to 0.8 cm higher than the expert's own.
AIM_ERRORS_M = tuple(
    (x, y, z)
    for x in (-0.01, 0.0)
    for y in (-0.006, -0.003, 0.0, 0.005)
    for z in (0.0, 0.005, 0.008)
)
# How far a candidate's parameters may be from the grasp it perturbs (uniform, either way).
POINT_SPREAD_M = 0.01
JOINT_SPREAD_RAD = 0.3
FINGER_JOINTS = ((1, 5, 9), (2, 6, 10), (3, 7, 11))  # MCP, PIP, DIP of the three fingers
THUMB_JOINTS = (12, 13, 14, 15)
# A grasp point further than this from the palm's origin is not on the hand (the LEAP hand's
# farthest surface point, the finger tips stretched, is about 0.17 m from it).
MAX_POINT_FROM_PALM_M = 0.2
# Results are written rounded to 1e-3 rad, so a joint at its limit may read a little past it.
LIMIT_TOLERANCE_RAD = 1e-3


@dataclass(frozen=True)
class SearchOptions:
    rounds: int = 2
    candidates_per_round: int = 12
    trials: int = 24  # per candidate in a round: each aim error once, with its own seed
    finalists: int = 3
    final_trials: int = 48  # per finalist, on seeds after the rounds'
    first_seed: int = 300  # clear of the demonstrations' (0-49) and the evaluation's (100-149)
    rng_seed: int = 0
    workers: int = 2


@dataclass(frozen=True)
class Scored:
    grasp: Grasp
    successes: int
    trials: int
    round: int  # 0: the grasp the search starts from

    def as_json(self) -> dict:
        rounded = Grasp(self.grasp.point_in_palm_m.round(4), self.grasp.closed_hand_rad.round(3))
        return {
            **rounded.as_json(),
            "successes": self.successes,
            "trials": self.trials,
            "round": self.round,
        }


def read_grasp(path: Path) -> Grasp:
    """The grasp a file holds: a grasp-search results file's best finalist, or one object with
    the finalists' `point_in_palm_m` (3, m) and `closed_hand_rad` (the hand's joints in contract
    order, within the robot URDF's limits). Raises ValueError naming the file and the field."""
    try:
        document = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not a readable JSON file ({err})") from err
    where = str(path)
    if isinstance(document, dict) and "finalists" in document:
        if not isinstance(document["finalists"], list) or not document["finalists"]:
            raise ValueError(f"{where}: `finalists` is empty")
        document, where = document["finalists"][0], f"{where}: finalists[0]"
    if not isinstance(document, dict):
        raise ValueError(f"{where}: expected an object with point_in_palm_m and closed_hand_rad")
    limits = read_joint_limits(ROBOT_URDF.read_text())
    fields = {"point_in_palm_m": 3, "closed_hand_rad": HAND_JOINTS}
    values = {}
    for name, length in fields.items():
        try:
            value = np.asarray(document[name], dtype=float)
        except KeyError:
            raise ValueError(f"{where}: `{name}` is missing") from None
        except (TypeError, ValueError):
            raise ValueError(f"{where}: `{name}` is not a list of numbers") from None
        if value.shape != (length,) or not np.all(np.isfinite(value)):
            raise ValueError(f"{where}: `{name}` must be {length} finite numbers")
        values[name] = value
    if np.linalg.norm(values["point_in_palm_m"]) > MAX_POINT_FROM_PALM_M:
        raise ValueError(
            f"{where}: `point_in_palm_m` is more than {MAX_POINT_FROM_PALM_M} m from the palm"
        )
    hand = values["closed_hand_rad"]
    lower, upper = limits.lower_rad[:HAND_JOINTS], limits.upper_rad[:HAND_JOINTS]
    outside = np.flatnonzero(
        (hand < lower - LIMIT_TOLERANCE_RAD) | (hand > upper + LIMIT_TOLERANCE_RAD)
    )
    if outside.size:
        j = int(outside[0])
        raise ValueError(
            f"{where}: `closed_hand_rad[{j}]` = {hand[j]:g} is outside the hand's limits"
            f" [{lower[j]:g}, {upper[j]:g}]"
        )
    return Grasp(values["point_in_palm_m"], np.clip(hand, lower, upper))


def trial_plan(first_seed: int, count: int) -> list[tuple[int, tuple[float, float, float]]]:
    """`count` (seed, aim error) pairs: consecutive seeds, cycling through AIM_ERRORS_M."""
    return [(first_seed + i, AIM_ERRORS_M[i % len(AIM_ERRORS_M)]) for i in range(count)]


def perturb(grasp: Grasp, rng: np.random.Generator, limits: JointLimits) -> Grasp:
    """A candidate near `grasp`, its hand within `limits` (the robot URDF's)."""
    point = grasp.point_in_palm_m + rng.uniform(-POINT_SPREAD_M, POINT_SPREAD_M, 3)
    hand = grasp.closed_hand_rad.copy()
    for joints in (*FINGER_JOINTS, *((j,) for j in THUMB_JOINTS)):
        hand[list(joints)] += rng.uniform(-JOINT_SPREAD_RAD, JOINT_SPREAD_RAD)
    hand = np.clip(hand, limits.lower_rad[:HAND_JOINTS], limits.upper_rad[:HAND_JOINTS])
    return Grasp(point, hand)


_IK: ArmInverseKinematics | None = None


def _episode_succeeds(trial: tuple[Grasp, int, tuple[float, float, float]]) -> bool:
    global _IK  # one solver per worker process: building it loads the robot model
    if _IK is None:
        _IK = ArmInverseKinematics()
    grasp, seed, aim_error_m = trial
    episode = run_episode(
        "pickplace", seed, _IK, aim_error_m=np.asarray(aim_error_m), grasp_attempts=1, grasp=grasp
    )
    return episode.success


def score(
    grasps: Sequence[Grasp],
    plan: Sequence[tuple[int, tuple[float, float, float]]],
    pool: ProcessPoolExecutor,
) -> list[int]:
    """Successes of each grasp over the same trials."""
    trials = [(grasp, seed, aim) for grasp in grasps for seed, aim in plan]
    held = list(pool.map(_episode_succeeds, trials, chunksize=4))
    return [int(sum(held[i * len(plan) : (i + 1) * len(plan)])) for i in range(len(grasps))]


def search(
    options: SearchOptions,
    start: Grasp = TOY_GRASP,
    report: Callable[[str], None] = print,
) -> tuple[list[Scored], list[Scored]]:
    """Every candidate of the rounds and the finalists rescored, best first."""
    rng = np.random.default_rng(options.rng_seed)
    limits = read_joint_limits(ROBOT_URDF.read_text())
    plan = trial_plan(options.first_seed, options.trials)
    final_plan = trial_plan(options.first_seed + options.trials, options.final_trials)
    scored: list[Scored] = []
    with ProcessPoolExecutor(max_workers=options.workers) as pool:
        (start_successes,) = score([start], plan, pool)
        scored.append(Scored(start, start_successes, len(plan), 0))
        report(f"round 0: the starting grasp holds {start_successes}/{len(plan)}")
        best = scored[0]
        for round_number in range(1, options.rounds + 1):
            grasps = [perturb(best.grasp, rng, limits) for _ in range(options.candidates_per_round)]
            for grasp, successes in zip(grasps, score(grasps, plan, pool), strict=True):
                scored.append(Scored(grasp, successes, len(plan), round_number))
            best = max(scored, key=lambda s: s.successes)
            report(
                f"round {round_number}: best so far {best.successes}/{len(plan)}"
                f" (round {best.round})"
            )
        ranked = sorted(scored, key=lambda s: -s.successes)
        chosen = ranked[: options.finalists]
        if not any(s.round == 0 for s in chosen):
            chosen.append(scored[0])  # the starting grasp, to compare against on new seeds
        final = score([s.grasp for s in chosen], final_plan, pool)
    finalists = sorted(
        (Scored(s.grasp, n, len(final_plan), s.round) for s, n in zip(chosen, final, strict=True)),
        key=lambda s: -s.successes,
    )
    for s in finalists:
        report(f"finalist of round {s.round}: {s.successes}/{len(final_plan)} on new seeds")
    return ranked, finalists


def write_results(
    path: Path, options: SearchOptions, ranked: list[Scored], finalists: list[Scored]
) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    document = {
        "options": options.__dict__,
        "aim_errors_m": AIM_ERRORS_M,
        "finalists": [s.as_json() for s in finalists],
        "candidates": [s.as_json() for s in ranked],
    }
    path.write_text(json.dumps(document, indent=2) + "\n")
