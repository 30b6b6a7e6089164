"""Expert demonstrations recorded through the edge agent's own recording path.

`cordvip-sim make-bundle --record-via edge`: the simulated cell and the scripted expert's
gateway (cordvip.sim.expert_gateway) run in this process, the point-cloud service
(`PointCloudService`) and `cordvip edge --drivers sim --record DATA --pointcloud ...
--record-successes-only` as child processes on free loopback ports (`evaluate.Child`). One
agent run plays episodes on consecutive seeds at the authors' 5 Hz and commits those the cell
judged successful, their clouds and contact maps made by the service at the model's point
counts (hand points and sampling mode as the service's defaults, each object's points by
`--record-object-points`: the split `CloudSettings.object_budgets` gives). Runs go on from the
next seed until `count` demonstrations are committed; more than `max_seeds` seeds tried is an
error, as for `record_demos`.

`joint_action[k]` is, as in-process, the authors' action by default: the measured state of
frame min(k + ACTION_LOOKAHEAD_FRAMES, T - 1) of its episode (the agent's
`ACTION_LOOKAHEAD_FRAMES` in `cordvip_edge::recording`), not what the agent commanded. With
`action_source="commanded"` (the agent's `--record-actions commanded`) it is the target the
agent sent the cell at frame min(k + 1, T - 1), the end of the frame's control period: the
expert's answer to frame k as the agent streamed it.

What differs from the in-process recording (`record_demos` + `build_dataset`):

- An episode ends when the cell first judges it a success (the agent asks every control
  period), else when the expert's script and its settling steps are over; the in-process
  recorder always plays the script to its end.
- Its first frame is usually captured before the session is accepted: the robot at rest at
  home, told to stay there.
- No scene clouds: the agent records the first object's pose only, so the scene cannot be
  replayed for the DP3 baseline.
"""

from __future__ import annotations

import time
from contextlib import ExitStack
from pathlib import Path

import zarr

from cordvip.sim.demos import (
    CloudSettings,
    DatasetSummary,
    DemoError,
    Log,
    PointCloudService,
    describe_service,
)
from cordvip.sim.evaluate import (
    Child,
    EvalError,
    read_report_episodes,
    sigterm_as_interrupt,
    trial_timeout_s,
)
from cordvip.sim.expert_gateway import start_expert_gateway
from cordvip.sim.server import DEFAULT_REAL_TIME_FACTOR, start_server
from cordvip.sim.tasks import CONTROL_PERIOD_S, TASKS
from cordvip.train.dataset.zarr_store import DatasetError, read_dataset

# The agent observes at the cell's control rate (the expert's steps are one control period
# apart).
AGENT_RATE_HZ = DEFAULT_REAL_TIME_FACTOR / CONTROL_PERIOD_S


def _quiet(_: str) -> None:
    pass


def edge_command(
    binary: Path,
    task_name: str,
    first_seed: int,
    episodes: int,
    sim_address: str,
    gateway_address: str,
    pointcloud_address: str,
    object_points: dict[str, int],
    data: Path,
    report: Path,
    action_source: str = "measured",
) -> list[str]:
    """`cordvip edge` playing `episodes` episodes from `first_seed` and committing the
    successful ones into `data`, each action from `action_source`."""
    budgets = ",".join(f"{object_id}={points}" for object_id, points in object_points.items())
    return [str(binary), "edge", "--drivers", "sim", "--sim", f"http://{sim_address}",
            "--sim-task", task_name, "--sim-seed", str(first_seed),
            "--episodes", str(episodes), "--rate-hz", f"{AGENT_RATE_HZ:g}",
            "--gateway", f"http://{gateway_address}",
            "--record", str(data), "--record-successes-only", "--record-actions", action_source,
            "--pointcloud", f"http://{pointcloud_address}", "--record-object-points", budgets,
            "--report", str(report)]  # fmt: skip


def record_dataset_via_edge(
    path: Path,
    task_name: str,
    count: int,
    first_seed: int,
    binary: Path,
    log_dir: Path,
    settings: CloudSettings,
    max_seeds: int | None = None,
    log: Log = _quiet,
    action_source: str = "measured",
) -> DatasetSummary:
    """`count` successful expert episodes from seeds `first_seed`, `first_seed + 1`, ...,
    recorded by `binary`'s edge agent into `path`; every process's log goes to `log_dir`."""
    if task_name not in TASKS:
        raise DemoError(f"unknown task {task_name!r} (known: {', '.join(TASKS)})")
    if count <= 0:
        raise DemoError(f"the number of demonstrations must be positive, got {count}")
    if settings.scene_points:
        raise DemoError(
            "--record-via edge records no scene clouds (the agent keeps the first object's pose"
            " only, so the scene cannot be replayed): --method dp3 and --scene-clouds need"
            " --record-via in-process"
        )
    if path.exists():
        raise DemoError(f"{path} exists; the agent would append to it")
    max_seeds = 2 * count if max_seeds is None else max_seeds
    budgets = settings.object_budgets(TASKS[task_name]())
    log_dir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    seeds: list[int] = []
    skipped: list[int] = []
    service_flags = ["--hand-points", str(settings.hand_points),
                     "--mode", settings.hand_sampling_mode]  # fmt: skip
    with sigterm_as_interrupt(), ExitStack() as stack:
        cell = start_server("127.0.0.1:0", DEFAULT_REAL_TIME_FACTOR, settings.image_size)
        stack.callback(cell.stop)
        service = stack.enter_context(PointCloudService(binary, service_flags))
        expert = start_expert_gateway(cell.loop, "127.0.0.1:0", service.address)
        stack.callback(expert.stop)
        description = describe_service(service.stub)
        log(
            f"cell and expert gateway on ports {cell.port} and {expert.port}, point-cloud"
            f" service {service.address} (seed {description['seed']})"
        )
        seed = first_seed
        while len(seeds) < count:
            if seed - first_seed >= max_seeds:
                raise DemoError(
                    f"{task_name}: only {len(seeds)} of {count} demonstrations succeeded"
                    f" in {max_seeds} seeds from {first_seed}"
                )
            episodes = min(count - len(seeds), first_seed + max_seeds - seed)
            name = f"edge-seeds-{seed}-{seed + episodes - 1}"
            report = log_dir / f"{name}.json"
            command = edge_command(binary, task_name, seed, episodes,
                                   f"127.0.0.1:{cell.port}", f"127.0.0.1:{expert.port}",
                                   service.address, budgets, path, report,
                                   action_source)  # fmt: skip
            run_started = time.perf_counter()
            try:
                with Child(f"cordvip edge ({name})", command, log_dir / f"{name}.log") as edge:
                    status = edge.wait(episodes * trial_timeout_s(task_name, None))
                    if status != 0:
                        raise DemoError(
                            f"{edge.name} exited with status {status}; {edge.describe_log()}"
                        )
                judged = read_report_episodes(report)
            except EvalError as err:
                raise DemoError(str(err)) from err
            if [e["seed"] for e in judged] != list(range(seed, seed + episodes)):
                raise DemoError(f"{report}: expected seeds {seed}..{seed + episodes - 1}")
            for episode in judged:
                verdict = "kept" if episode["success"] else "FAILED, skipped"
                (seeds if episode["success"] else skipped).append(episode["seed"])
                log(
                    f"demo {len(seeds)}/{count}: {task_name} seed {episode['seed']},"
                    f" judged after {episode['steps']} steps, {verdict}"
                )
            log(f"{name}: {time.perf_counter() - run_started:.1f} s")
            seed += episodes
    try:
        committed = read_dataset(path, [])
    except DatasetError as err:
        raise DemoError(f"the agent's recording {path}: {err}") from err
    ends = [int(end) for end in committed.episode_ends]
    if len(ends) != len(seeds):
        raise DemoError(
            f"{path}: the agent committed {len(ends)} episodes, the cell judged {len(seeds)}"
            " successful"
        )
    if committed.hand_sampling_mode != settings.hand_sampling_mode:
        raise DemoError(
            f"{path}: hand clouds made in {committed.hand_sampling_mode!r} mode,"
            f" {settings.hand_sampling_mode!r} was asked for"
        )
    summary = DatasetSummary(
        path=str(path),
        task=task_name,
        seeds=seeds,
        skipped_seeds=skipped,
        episode_steps=[end - start for start, end in zip([0, *ends[:-1]], ends, strict=True)],
        hand_points=settings.hand_points,
        object_points=budgets,
        scene_points=0,
        hand_sampling_mode=settings.hand_sampling_mode,
        pointcloud_service=description,
        wall_s=time.perf_counter() - started,
        recorded_via="edge",
        action_source=action_source,
    )
    # Provenance beside the agent's own attributes, as build_dataset writes it.
    zarr.open_group(store=str(path), mode="r+").attrs["cordvip_sim_demos"] = summary.to_dict()
    log(f"dataset {path}: {len(seeds)} episodes, {summary.frames} frames")
    return summary
