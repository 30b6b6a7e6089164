"""Scripted experts for the simulated tasks, and episodes recorded from them in memory.

An expert sees what a privileged observer of the cell can read over the wire (the 22 joint
positions and ground-truth object poses in the base frame) and answers, once per control
step (5 Hz, the paper's rate), with 22 absolute joint targets in the contract order, the
policy's action convention. The arm follows Cartesian waypoints of a point between the palm
and the fingers ("grasp point") through damped-least-squares inverse kinematics on MuJoCo's
Jacobians; the hand moves between fixed grasp synergies.

Recording (`run_episode`) keeps every step in memory: the measured joint state, the commanded
targets and the object poses; `Episode.actions_ahead` gives the authors' `joint_action` (the
measured state `ACTION_LOOKAHEAD_FRAMES` frames later). Writing demonstrations into the zarr
layout is the edge agent's recording path, which builds the point clouds with the point-cloud
service.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from cordvip.sim.cell import Cell, rotation_to_quat
from cordvip.sim.objects import BOWL, BOWL_HEIGHT_M, CUP, TOY, SceneObject
from cordvip.sim.tasks import CONTROL_PERIOD_S, TASKS, FlipCup, Outcome, PickPlace, Task
from cordvip.train.config import HAND_JOINTS, JOINT_DIM
from cordvip.train.dataset.synthetic import ACTION_LOOKAHEAD_FRAMES


@dataclass(frozen=True)
class Grasp:
    """A point in the palm frame that the arm puts on the object, and the hand's closed shape.

    Hand joints in contract order: per finger side (0), MCP forward (1), PIP, DIP; the thumb
    swings under the palm (12), turns (13) and flexes toward the fingers (14, 15).
    """

    point_in_palm_m: np.ndarray
    closed_hand_rad: np.ndarray

    def as_json(self) -> dict[str, list[float]]:
        """The form grasp files hold (grasp_search.read_grasp reads it back)."""
        return {
            "point_in_palm_m": self.point_in_palm_m.tolist(),
            "closed_hand_rad": self.closed_hand_rad.tolist(),
        }


# Found by trying grasps in the simulator: a random search over grasp point and synergy on six
# PickPlace seeds, the best checked on 24 more. The toy wants the thumb far under the palm
# and straighter finger tips; the lying cup, a wider cylinder, holds best with the grasp point
# nearer the finger roots and the fingers curled further (an earlier candidate of the search).
# `cordvip-sim grasp-search` found a toy grasp that holds more often shown the toy off its
# aim (assets/grasps/toy-searched.json). A policy trained on its demonstrations alone did worse
# closed loop; with pushed, carry-pushed and offset-hold demonstrations it makes the shipped
# bundle (`make-bundle --grasp`, assets/bundles/README.md). TOY_GRASP stays the default: the
# expert's tests and seeds rest on it.
TOY_GRASP = Grasp(
    np.array([0.045, -0.038, -0.055]),
    np.array([0.0, 1.4, 0.8, 0.4, 0.0, 1.4, 0.8, 0.4, 0.0, 1.4, 0.8, 0.4, 1.8, 0.0, 1.0, 0.0]),
)
CUP_GRASP = Grasp(
    np.array([0.015, -0.038, -0.062]),
    np.array([0.0, 1.4, 1.2, 0.8, 0.0, 1.4, 1.2, 0.8, 0.0, 1.4, 1.2, 0.8, 1.6, 0.0, 1.0, 0.5]),
)
OPEN_HAND = np.zeros(HAND_JOINTS)

UP = np.array([0.0, 0.0, 1.0])
# Heights of the scripts' moves, m: above an object before going down to it, lifting it,
# the toy's centre above the bowl's rim when it is let go, and backing off after.
HOVER_M = 0.10
LIFT_M = 0.15
DROP_ABOVE_RIM_M = 0.06
RETREAT_M = 0.08
CUP_LIFT_M = 0.12
# Control steps over which the hand closes on an object (slowly, so it settles into the
# grasp instead of being knocked away) and opens.
CLOSE_STEPS = 6
OPEN_STEPS = 3

# Cartesian speeds of the grasp point, m/s: free moves, and moves near an object.
TRAVEL_SPEED_M_PER_S = 0.2
APPROACH_SPEED_M_PER_S = 0.08
# Turning speed of the palm, rad/s.
TURN_SPEED_RAD_PER_S = 0.6

# FlipCup: where the grasp point goes on the lying cup (above its axis, so the palm rests on
# its top, and along it toward the opening), and how high above the table it is let go.
CUP_GRASP_ABOVE_AXIS_M = 0.015
CUP_GRASP_TOWARD_OPENING_M = 0.025
CUP_RELEASE_HEIGHT_M = 0.005

# PickPlace: grasps the script tries before it gives up, and by how much the toy must have
# risen with the hand at the top of the lift for the grasp to count as holding it, m: half the
# lift, so that a toy slipping low in the hand is let go of and grasped again (recovery
# demonstrations, demos.py, were kept from 12 of 33 seeds so, from 12 of 64 with 3 cm). A
# missed grasp is let go of, and the next one aims at where the toy lies by then.
GRASP_ATTEMPTS = 3
HELD_RISE_M = LIFT_M / 2

# Control steps that hold the last target after a script ends, so that what it let go of comes
# to rest before the task's success test.
SETTLE_STEPS = 3

# Pushed demonstrations (ArmPush): control steps over which a push reaches its full offset,
# and where in the script a push counts its steps from: the episode's start ("approach", the
# hand on its way to the toy) or the step at which the hand, holding the toy, sets off for the
# bowl ("carry", PickPlace only).
PUSH_RAMP_STEPS = 3
PUSH_PHASES = ("approach", "carry")

IK_ITERATIONS = 100
IK_DAMPING = 1e-4
IK_TOLERANCE_M = 1e-5
IK_TOLERANCE_RAD = 1e-4


@dataclass(frozen=True)
class Waypoint:
    """Where the grasp point goes (base frame), with which palm orientation and hand shape."""

    grasp_point_m: np.ndarray
    palm_rotation: np.ndarray
    hand_rad: np.ndarray


class ArmInverseKinematics:
    """Arm joints placing the palm's grasp point and orientation; the hand joints pass through.

    Damped least squares (Levenberg-Marquardt steps) on MuJoCo's point Jacobian of the palm, on
    a robot-only copy of the cell's model, so solving never touches the simulated scene.
    """

    def __init__(self) -> None:
        self._cell = Cell(())
        self._model = self._cell.model
        self._data = self._cell.data
        self._palm = self._model.body("palm").id
        self._qpos = self._cell.qpos_indices
        self._arm_dofs = self._cell.dof_indices[HAND_JOINTS:]
        self._lower = self._cell.limits.lower_rad
        self._upper = self._cell.limits.upper_rad

    def palm_point(
        self, joints_rad: np.ndarray, point_in_palm_m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: a palm-frame point and the palm rotation, base frame."""
        self._data.qpos[self._qpos] = joints_rad
        mujoco.mj_kinematics(self._model, self._data)
        palm_rotation = self._data.xmat[self._palm].reshape(3, 3).copy()
        return self._data.xpos[self._palm] + palm_rotation @ point_in_palm_m, palm_rotation

    def solve(
        self, seed_rad: np.ndarray, waypoint: Waypoint, point_in_palm_m: np.ndarray
    ) -> np.ndarray:
        """Joints that put `point_in_palm_m` on the waypoint with its palm rotation."""
        q = np.array(seed_rad, dtype=float)
        q[:HAND_JOINTS] = waypoint.hand_rad
        jac_position = np.zeros((3, self._model.nv))
        jac_rotation = np.zeros((3, self._model.nv))
        for _ in range(IK_ITERATIONS):
            point, palm_rotation = self.palm_point(q, point_in_palm_m)
            position_error = waypoint.grasp_point_m - point
            rotation_error = np.zeros(3)
            mujoco.mju_quat2Vel(
                rotation_error, rotation_to_quat(waypoint.palm_rotation @ palm_rotation.T), 1.0
            )
            if (
                np.linalg.norm(position_error) < IK_TOLERANCE_M
                and np.linalg.norm(rotation_error) < IK_TOLERANCE_RAD
            ):
                break
            mujoco.mj_comPos(self._model, self._data)
            mujoco.mj_jac(self._model, self._data, jac_position, jac_rotation, point, self._palm)
            jacobian = np.vstack([jac_position[:, self._arm_dofs], jac_rotation[:, self._arm_dofs]])
            error = np.concatenate([position_error, rotation_error])
            step = jacobian.T @ np.linalg.solve(
                jacobian @ jacobian.T + IK_DAMPING * np.eye(6), error
            )
            q[HAND_JOINTS:] += step
        return np.clip(q, self._lower, self._upper)


@dataclass(frozen=True)
class ArmPush:
    """A push of the arm off the script's path, as a disturbance or a learnt policy's own drift
    would put it there, so that a demonstration shows the way back (noise injection in the
    spirit of DART, Laskey et al. 2017: states off the expert's path, labelled by the expert).

    From control step `start_step` of its phase (PUSH_PHASES) the grasp point's targets leave
    the script's waypoints, reaching `offset_m` (base frame) in `ramp_steps` equal parts, then
    return to them at the approach speed while the script goes on. The script itself, its
    waypoints and the object poses it aims at, is not changed by the push; PickPlace's script
    only waits over the bowl until the push is undone before it lets go.
    """

    start_step: int
    offset_m: np.ndarray
    ramp_steps: int = PUSH_RAMP_STEPS
    phase: str = "approach"

    def __post_init__(self) -> None:
        if self.phase not in PUSH_PHASES:
            raise ValueError(f"push phase {self.phase!r} is not one of {', '.join(PUSH_PHASES)}")

    @property
    def recovering_from(self) -> int:
        """The first control step whose observation holds the whole push and from which every
        target brings the hand back: where a demonstration of the way back starts."""
        return self.start_step + self.ramp_steps

    @property
    def undone_at(self) -> int:
        """The first control step whose targets are the script's own again."""
        length_m = float(np.linalg.norm(self.offset_m))
        back_m_per_step = APPROACH_SPEED_M_PER_S * CONTROL_PERIOD_S
        return self.recovering_from + max(0, int(np.ceil(length_m / back_m_per_step)) - 1)

    def offset_at(self, step: int) -> np.ndarray:
        """How far the targets of control step `step` (counted from 0) are off the script's."""
        if step < self.start_step:
            return np.zeros(3)
        if step < self.recovering_from:
            return self.offset_m * ((step - self.start_step + 1) / self.ramp_steps)
        back_m = (step - self.recovering_from + 1) * APPROACH_SPEED_M_PER_S * CONTROL_PERIOD_S
        length_m = float(np.linalg.norm(self.offset_m))
        return self.offset_m * max(0.0, 1.0 - back_m / length_m) if length_m else np.zeros(3)


@dataclass
class Observation:
    """What the expert reads each step: joint positions and object poses, base frame."""

    joints_rad: np.ndarray
    objects_in_base: dict[str, np.ndarray]


def _lerp_rotation(start: np.ndarray, end: np.ndarray, fraction: float) -> np.ndarray:
    """Rotation a fraction of the way from `start` to `end` about their relative axis."""
    velocity = np.zeros(3)
    mujoco.mju_quat2Vel(velocity, rotation_to_quat(end @ start.T), 1.0)
    turn = np.zeros(4)
    mujoco.mju_axisAngle2Quat(
        turn,
        velocity / (np.linalg.norm(velocity) or 1.0),
        float(np.linalg.norm(velocity)) * fraction,
    )
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, turn)
    return rotation.reshape(3, 3) @ start


def _angle_between(a: np.ndarray, b: np.ndarray) -> float:
    velocity = np.zeros(3)
    mujoco.mju_quat2Vel(velocity, rotation_to_quat(b @ a.T), 1.0)
    return float(np.linalg.norm(velocity))


@dataclass
class _Progress:
    """Where a running script is: the latest observation, waypoint and joint targets."""

    observation: Observation
    waypoint: Waypoint
    targets_rad: np.ndarray


class ScriptedExpert:
    """Plays a task's script; `act` returns the next 22 targets, or None when it is done.

    A script is a generator of waypoints, one per control step; it reads the observation of
    the step it is resumed in, so a phase can aim at where an object is by then.

    PickPlace's script makes up to `grasp_attempts` grasps; `missed_grasps_at` lists the
    control steps (counted from 0, one per `act` call) at which it found its lifted hand
    empty. With `first_aim_error_m` its first grasp is shown every object that far (base
    frame) from where it is, the way a pose estimate that far off would show it; later grasps
    see the true poses. FlipCup's script makes one grasp. With `push` the arm's targets are
    pushed off the script's path and brought back (ArmPush); `push_phase_from` is the control
    step its phase began at, None while it has not. `carry_from` is the control step at which
    PickPlace's hand, holding the toy, set off for the bowl (None before). `grasp` replaces the
    task's own (TOY_GRASP, CUP_GRASP), for a search over grasps.
    """

    def __init__(
        self,
        task: Task,
        ik: ArmInverseKinematics | None = None,
        first_aim_error_m: np.ndarray | None = None,
        grasp_attempts: int = GRASP_ATTEMPTS,
        push: ArmPush | None = None,
        grasp: Grasp | None = None,
    ) -> None:
        if not isinstance(task, PickPlace | FlipCup):
            raise ValueError(f"no scripted expert for task {task.name}")
        if grasp_attempts < 1:
            raise ValueError(f"grasp_attempts must be at least 1, got {grasp_attempts}")
        if push is not None and push.phase == "carry" and not isinstance(task, PickPlace):
            raise ValueError(f"{task.name}: a push during the carry needs PickPlace's script")
        self.task = task
        self._ik = ik or ArmInverseKinematics()
        if grasp is None:
            grasp = TOY_GRASP if isinstance(task, PickPlace) else CUP_GRASP
        self._grasp = grasp
        self._first_aim_error_m = first_aim_error_m
        self._grasp_attempts = grasp_attempts
        self._push = push
        self._attempt = 0
        self._steps = 0
        self.carry_from: int | None = None
        self.missed_grasps_at: list[int] = []
        self._script: Iterator[Waypoint] | None = None
        self._progress: _Progress | None = None

    @property
    def push_phase_from(self) -> int | None:
        """The control step the push's phase began at: 0, or where the carry began."""
        if self._push is None:
            return None
        return 0 if self._push.phase == "approach" else self.carry_from

    @property
    def push_recovering_from(self) -> int | None:
        """The control step from which the push's way back is in the observation."""
        start = self.push_phase_from
        return None if start is None or self._push is None else start + self._push.recovering_from

    def act(self, observation: Observation) -> np.ndarray | None:
        if self._progress is None:
            point, rotation = self._ik.palm_point(
                observation.joints_rad, self._grasp.point_in_palm_m
            )
            start = Waypoint(point, rotation, observation.joints_rad[:HAND_JOINTS].copy())
            self._progress = _Progress(observation, start, observation.joints_rad.copy())
            script = self._pick_place() if isinstance(self.task, PickPlace) else self._flip_cup()
            self._script = script
        progress = self._progress
        progress.observation = observation
        waypoint = next(self._script, None) if self._script is not None else None
        if waypoint is None:
            return None
        aimed = waypoint
        if self._push is not None and self.push_phase_from is not None:
            offset_m = self._push.offset_at(self._steps - self.push_phase_from)
            aimed = replace(waypoint, grasp_point_m=waypoint.grasp_point_m + offset_m)
        progress.targets_rad = self._ik.solve(
            progress.targets_rad, aimed, self._grasp.point_in_palm_m
        )
        progress.waypoint = waypoint
        self._steps += 1
        return progress.targets_rad.copy()

    # ---- motion primitives (each yields one waypoint per control step) --------------------

    @property
    def _now(self) -> _Progress:
        if self._progress is None:
            raise RuntimeError("a script runs only inside act()")
        return self._progress

    def _pose(self, object_id: str) -> np.ndarray:
        pose = self._now.observation.objects_in_base[object_id]
        if self._attempt > 0 or self._first_aim_error_m is None:
            return pose
        shifted = pose.copy()
        shifted[:3, 3] += self._first_aim_error_m
        return shifted

    def move(
        self,
        point_m: np.ndarray,
        rotation: np.ndarray | None = None,
        hand_rad: np.ndarray | None = None,
        speed_m_per_s: float = TRAVEL_SPEED_M_PER_S,
    ) -> Iterator[Waypoint]:
        """A straight line at `speed`, turning and shaping the hand on the way."""
        start = self._now.waypoint
        rotation = start.palm_rotation if rotation is None else rotation
        hand = start.hand_rad if hand_rad is None else hand_rad
        distance = float(np.linalg.norm(point_m - start.grasp_point_m))
        turn = _angle_between(start.palm_rotation, rotation)
        steps = max(
            1,
            int(np.ceil(distance / (speed_m_per_s * CONTROL_PERIOD_S))),
            int(np.ceil(turn / (TURN_SPEED_RAD_PER_S * CONTROL_PERIOD_S))),
        )
        for i in range(1, steps + 1):
            fraction = i / steps
            yield Waypoint(
                start.grasp_point_m + (point_m - start.grasp_point_m) * fraction,
                _lerp_rotation(start.palm_rotation, rotation, fraction),
                start.hand_rad + (hand - start.hand_rad) * fraction,
            )

    def shape_hand(self, hand_rad: np.ndarray, steps: int) -> Iterator[Waypoint]:
        """Moves the hand joints to `hand_rad` in equal parts over `steps`, the arm still."""
        start = self._now.waypoint
        for i in range(1, steps + 1):
            yield Waypoint(
                start.grasp_point_m,
                start.palm_rotation,
                start.hand_rad + (hand_rad - start.hand_rad) * (i / steps),
            )

    def hold(self, steps: int) -> Iterator[Waypoint]:
        for _ in range(steps):
            yield self._now.waypoint

    def _steps_until_push_undone(self) -> int:
        """Control steps from the next one until the push's targets are the script's again."""
        if self._push is None or self.push_phase_from is None:
            return 0
        return max(0, self.push_phase_from + self._push.undone_at - self._steps)

    # ---- the task scripts -----------------------------------------------------------------

    def _pick_place(self) -> Iterator[Waypoint]:
        for attempt in range(self._grasp_attempts):
            self._attempt = attempt
            if attempt > 0:
                yield from self.shape_hand(OPEN_HAND, steps=OPEN_STEPS)
            toy = self._pose(TOY.object_id)
            # Fingers across the toy's body: the finger row (palm y) along its long axis.
            rotation = palm_down(toy[:3, 0])
            yield from self.move(toy[:3, 3] + UP * HOVER_M, rotation)
            toy = self._pose(TOY.object_id)
            yield from self.move(toy[:3, 3], rotation, speed_m_per_s=APPROACH_SPEED_M_PER_S)
            yield from self.shape_hand(self._grasp.closed_hand_rad, steps=CLOSE_STEPS)
            yield from self.move(toy[:3, 3] + UP * LIFT_M, speed_m_per_s=APPROACH_SPEED_M_PER_S)
            # Compared within one attempt, so an aim error shifts both heights alike.
            if self._pose(TOY.object_id)[2, 3] - toy[2, 3] >= HELD_RISE_M:
                break
            self.missed_grasps_at.append(self._steps)
        else:
            return
        # The fingers shift the toy in the hand as they close: aim the toy, not the hand.
        toy_from_grasp_point = self._pose(TOY.object_id)[:3, 3] - self._now.waypoint.grasp_point_m
        bowl = self._pose(BOWL.object_id)
        over_bowl = bowl[:3, 3] + UP * (BOWL_HEIGHT_M + DROP_ABOVE_RIM_M) - toy_from_grasp_point
        self.carry_from = self._steps
        yield from self.move(over_bowl)
        # A pushed hand is back over the bowl before it lets go: a demonstration never drops
        # the toy beside it.
        yield from self.hold(2 + self._steps_until_push_undone())
        yield from self.shape_hand(OPEN_HAND, steps=OPEN_STEPS)
        yield from self.move(over_bowl + UP * RETREAT_M, speed_m_per_s=APPROACH_SPEED_M_PER_S)
        yield from self.hold(3)

    def _flip_cup(self) -> Iterator[Waypoint]:
        cup = self._pose(CUP.object_id)
        axis = cup[:3, 2]  # base -> opening, horizontal while the cup lies
        # Finger row along the axis with the thumb toward the opening: once the hand has
        # turned the cup upright, the thumb points up, clear of the table when it opens.
        rotation = palm_down(axis, thumb_along=axis)
        # Palm face on the cup's top, toward the opening: once upright, the cup hangs low
        # enough in the hand for the wrist to clear the table.
        on_top = cup[:3, 3] + axis * CUP_GRASP_TOWARD_OPENING_M + UP * CUP_GRASP_ABOVE_AXIS_M
        yield from self.move(on_top + UP * HOVER_M, rotation)
        yield from self.move(on_top, rotation, speed_m_per_s=APPROACH_SPEED_M_PER_S)
        yield from self.shape_hand(self._grasp.closed_hand_rad, steps=CLOSE_STEPS)
        lifted = on_top + UP * CUP_LIFT_M
        yield from self.move(lifted, speed_m_per_s=APPROACH_SPEED_M_PER_S)
        # A quarter turn about the fingers' direction, the way that takes the opening up.
        fingers = rotation[:, 0]
        quarter = axis_angle(fingers, np.pi / 2)
        if (quarter @ axis)[2] < 0:
            quarter = axis_angle(fingers, -np.pi / 2)
        upright = quarter @ rotation
        yield from self.move(lifted, upright)
        yield from self.hold(2)
        # Down until the cup's base is just above the table, then let go and back away along
        # the back of the hand (now horizontal).
        base_height_m = file_origin(self._pose(CUP.object_id), CUP)[2]
        lower_by_m = max(base_height_m - CUP_RELEASE_HEIGHT_M, 0.0)
        yield from self.move(
            self._now.waypoint.grasp_point_m - UP * lower_by_m,
            speed_m_per_s=APPROACH_SPEED_M_PER_S,
        )
        yield from self.shape_hand(OPEN_HAND, steps=OPEN_STEPS)
        back = self._now.waypoint.grasp_point_m + upright[:, 2] * RETREAT_M
        yield from self.move(back, speed_m_per_s=APPROACH_SPEED_M_PER_S)
        yield from self.move(back + UP * HOVER_M)
        yield from self.hold(3)


def file_origin(object_in_base: np.ndarray, scene_object: SceneObject) -> np.ndarray:
    """Where an object's file frame origin is (the model frame is shifted to its centroid)."""
    centroid = scene_object.mesh().surface_centroid()
    return object_in_base[:3, 3] - object_in_base[:3, :3] @ centroid


def axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, axis / np.linalg.norm(axis), angle_rad)
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, quat)
    return rotation.reshape(3, 3)


def palm_down(finger_row: np.ndarray, thumb_along: np.ndarray | None = None) -> np.ndarray:
    """Palm facing the table, the finger row along a horizontal direction.

    Palm frame: x along the fingers, y along the finger row toward the thumb, z out of the back
    of the hand. Of the two ways to hold the hand, the one with the thumb along `thumb_along`
    is taken when it is given, else the one with the fingers away from the robot (base -y),
    as in the home pose.
    """
    row = np.array([finger_row[0], finger_row[1], 0.0])
    row /= np.linalg.norm(row)
    flip = row @ thumb_along < 0 if thumb_along is not None else np.cross(row, UP)[1] > 0
    if flip:
        row = -row
    return np.column_stack([np.cross(row, UP), row, UP])


# Where a demonstration's action labels come from. "measured" is the authors' rule (the joint
# state ACTION_LOOKAHEAD_FRAMES on). A hand closed on an object measures where the object
# stops its fingers, so played back as targets that state squeezes nothing: in this cell,
# replayed measured labels fail 49 of 50 FlipCup and 24 of 50 PickPlace episodes, where the
# commanded targets (which ask the fingers past the surface) replay all (BENCHMARKS.md).
ACTION_SOURCES = ("measured", "commanded")


@dataclass
class Episode:
    """One recorded demonstration, every array per control step."""

    task: str
    seed: int
    success: bool
    measures: dict[str, float]
    steps: int
    joint_state: np.ndarray  # (T, 22) measured, radians
    commanded: np.ndarray  # (T, 22) absolute targets sent this step
    object_poses: dict[str, np.ndarray] = field(default_factory=dict)  # (T, 7) xyz + wxyz
    # Control steps at which the expert found its lifted hand empty (PickPlace).
    missed_grasps_at: list[int] = field(default_factory=list)
    # The control step from which a pushed episode shows the way back (ArmPush.recovering_from
    # within its phase); None without a push or when its phase never began.
    push_recovering_from: int | None = None
    # The control step at which PickPlace's hand set off for the bowl with the toy; None when
    # it never did (and for FlipCup).
    carry_from: int | None = None

    def since(self, step: int) -> Episode:
        """The episode from control step `step` on, as if it had been recorded from there."""
        if not 0 <= step < self.steps:
            raise ValueError(f"step {step} is outside the episode's {self.steps} steps")
        return replace(
            self,
            steps=self.steps - step,
            joint_state=self.joint_state[step:],
            commanded=self.commanded[step:],
            object_poses={k: v[step:] for k, v in self.object_poses.items()},
            missed_grasps_at=[at - step for at in self.missed_grasps_at if at >= step],
            push_recovering_from=_since(self.push_recovering_from, step),
            carry_from=_since(self.carry_from, step),
        )

    def actions_ahead(self, frames: int = ACTION_LOOKAHEAD_FRAMES) -> np.ndarray:
        """The measured state `frames` steps later, the last frames taking the final state:
        by default the authors' action (ACTION_LOOKAHEAD_FRAMES)."""
        ahead = np.minimum(np.arange(self.steps) + frames, self.steps - 1)
        return self.joint_state[ahead]

    def action_labels(
        self, source: str, lookahead_frames: int = ACTION_LOOKAHEAD_FRAMES
    ) -> np.ndarray:
        """Each frame's training action from `source` (ACTION_SOURCES): the measured state
        `lookahead_frames` on, or the targets the expert commanded at that frame."""
        if source == "measured":
            return self.actions_ahead(lookahead_frames)
        if source == "commanded":
            return self.commanded
        raise ValueError(f"action source {source!r} is not one of {', '.join(ACTION_SOURCES)}")


def _since(at: int | None, step: int) -> int | None:
    """A control step `at` counted from `step`; None when it is not in the steps from there."""
    return None if at is None or at < step else at - step


def observe(cell: Cell) -> Observation:
    return Observation(
        cell.joint_positions(),
        {object_id: cell.object_in_base(object_id) for object_id in cell.objects},
    )


def pose_vector(pose: np.ndarray) -> np.ndarray:
    return np.concatenate([pose[:3, 3], rotation_to_quat(pose[:3, :3])])


def step_towards(cell: Cell, previous: np.ndarray, action: np.ndarray, substeps: int) -> None:
    """One control period of `substeps` physics steps, the targets moving from `previous` to
    `action` at the physics rate, the way the edge agent streams a step's targets."""
    for i in range(1, substeps + 1):
        cell.command(previous + (action - previous) * (i / substeps))
        cell.step()


def replay_targets(task_name: str, seed: int, targets: np.ndarray) -> Outcome:
    """Plays `targets` (T, 22), one row per control step, open loop from the start of `seed`'s
    episode and evaluates: what a policy that outputs exactly those actions would achieve.
    Like the expert's episodes, each step's targets are interpolated at the physics rate."""
    task = TASKS[task_name]()
    cell = Cell(task.objects)
    try:
        task.reset(cell, seed)
        substeps = round(CONTROL_PERIOD_S / cell.model.opt.timestep)
        previous = cell.target()
        for action in targets:
            step_towards(cell, previous, action, substeps)
            previous = action
        return task.evaluate(cell)
    finally:
        cell.close()


def run_episode(
    task_name: str,
    seed: int,
    ik: ArmInverseKinematics | None = None,
    settle_steps: int = SETTLE_STEPS,
    aim_error_m: np.ndarray | None = None,
    grasp_attempts: int = GRASP_ATTEMPTS,
    push: ArmPush | None = None,
    grasp: Grasp | None = None,
) -> Episode:
    """Resets a fresh cell for `seed`, plays the expert to its end and evaluates.

    Between control steps the targets are interpolated at the physics rate, the way the edge
    agent streams a step's targets to the servos. With `aim_error_m` the expert's first grasp
    is shown every object that far from where it is (the recording keeps the true poses): with
    `grasp_attempts=1`, how far a grasp may miss its aim and still hold, which a learnt
    policy's own error must stay under; with more, how the expert recovers from a miss. With
    `push` the arm is pushed off the script's path and brought back (ArmPush); `grasp` replaces
    the task's own.
    """
    task = TASKS[task_name]()
    cell = Cell(task.objects)
    task.reset(cell, seed)
    expert = ScriptedExpert(task, ik, aim_error_m, grasp_attempts, push, grasp)
    substeps = round(CONTROL_PERIOD_S / cell.model.opt.timestep)
    joint_state, commanded, poses = [], [], {object_id: [] for object_id in cell.objects}
    targets = cell.target()
    steps_left_to_settle = settle_steps
    while len(joint_state) < task.max_steps:
        observation = observe(cell)
        action = expert.act(observation)
        if action is None:
            if steps_left_to_settle == 0:
                break
            steps_left_to_settle -= 1
            action = targets
        joint_state.append(observation.joints_rad)
        commanded.append(action)
        for object_id, pose in observation.objects_in_base.items():
            poses[object_id].append(pose_vector(pose))
        step_towards(cell, targets, action, substeps)
        targets = action
    outcome = task.evaluate(cell)
    cell.close()
    return Episode(
        task_name,
        seed,
        outcome.success,
        outcome.measures,
        len(joint_state),
        np.asarray(joint_state).reshape(-1, JOINT_DIM),
        np.asarray(commanded).reshape(-1, JOINT_DIM),
        {object_id: np.asarray(values) for object_id, values in poses.items()},
        list(expert.missed_grasps_at),
        expert.push_recovering_from,
        expert.carry_from,
    )
