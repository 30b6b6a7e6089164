"""Checks, from the trace viewer's side, that a control step is one trace.

The compose smoke test (`cargo xtask test`) runs this inside the `traces`
container once the edge agent's episode is over:
`docker compose exec -T traces python - < deploy/docker/check-traces.py`.
It reads every span Phoenix holds through its REST API (what its UI shows;
the services export them over OTLP/gRPC to traces:4317) and looks for a
trace rooted at the edge agent's `edge.step` span with the gateway's
`gateway.step` under it, a stage span per backend call under that, and the
backend's server span under each stage span: the parent links that
tests/tests/trace_propagation.rs asserts within one process.

The pose tracker is on every step's path here: the simulated cell's
observations carry a depth frame, and with the edge agent's default
ground-truth poses also the objects' poses, from which the gateway restarts
the tracks each step (StartTrack); with `--sim-poses tracked` it follows
them in the depth instead (Track).

Prints one line naming a whole step trace, or exits 1 naming what the most
complete one lacks when none is whole by the deadline.
"""

import json
import sys
import time
import urllib.parse
import urllib.request
from collections import Counter, defaultdict
from dataclasses import dataclass
from typing import Any

SPANS_URL = "http://127.0.0.1:6006/v1/projects/default/spans"
# The most spans Phoenix returns in one page.
PAGE_LIMIT = 1000
# The edge agent's last spans are sent when it exits and the services'
# batch exporters send theirs every 5 s, but Phoenix stores what it receives
# in batches of its own, slowly on a loaded machine. The smoke test stops
# this command at 90 s (TRACE_CHECK_LIMIT in xtask/src/compose.rs).
DEADLINE_SECS = 60.0
POLL_SECS = 2.0
REQUEST_TIMEOUT_SECS = 10.0

EDGE_STEP = "edge.step"
GATEWAY_STEP = "gateway.step"

Span = dict[str, Any]


@dataclass(frozen=True)
class Call:
    """A backend call of one step: the gateway's stage span, told apart by
    its `timing` attribute, and the server span of the RPC it made."""

    service: str
    stage: str
    timing: str
    rpc: str


# Each step's calls in the gateway's order (gateway/src/step.rs), each
# entry the calls of which one must be in the trace: StartTrack on the first
# step of depth alone after the edge agent gave poses, Track on every step
# of depth alone (a step with given poses calls the tracker not at all).
STEP_CALLS: tuple[tuple[Call, ...], ...] = (
    (
        Call("pose-tracker", "pose_tracker", "pose_tracker_start", "StartTrack"),
        Call("pose-tracker", "pose_tracker", "pose_tracker", "Track"),
    ),
    (Call("pointcloud", "pointcloud", "pointcloud", "InteractionCloud"),),
    (Call("encoder", "encoder", "encoder_frames", "EncodeFrames"),),
    (Call("encoder", "encoder", "window_fusion", "FuseWindow"),),
    (Call("policy", "policy", "policy", "Predict"),),
)
# The gRPC service of each compose service: its server spans are named
# `<service>/<method>` (crates/telemetry/src/grpc_server.rs).
GRPC_SERVICES = {
    "pose-tracker": "cordvip.v1.PoseTrackerService",
    "pointcloud": "cordvip.v1.PointCloudService",
    "encoder": "cordvip.v1.EncoderService",
    "policy": "cordvip.v1.PolicyService",
}


def server_span_name(call: Call) -> str:
    return f"{GRPC_SERVICES[call.service]}/{call.rpc}"


class ViewerError(Exception):
    """Phoenix's REST API did not serve a page of spans."""


def fetch_spans(deadline: float) -> list[Span]:
    """Every span of Phoenix's default project, page after page."""
    spans: list[Span] = []
    cursor = None
    while True:
        query = {"limit": PAGE_LIMIT} | ({"cursor": cursor} if cursor else {})
        url = f"{SPANS_URL}?{urllib.parse.urlencode(query)}"
        left = deadline - time.monotonic()
        if left <= 0:
            raise ViewerError(f"{len(spans)} spans read, then out of time")
        try:
            with urllib.request.urlopen(
                url, timeout=min(left, REQUEST_TIMEOUT_SECS)
            ) as reply:
                page = json.load(reply)
        except (OSError, ValueError) as error:
            raise ViewerError(f"GET {url}: {error}") from error
        spans.extend(page.get("data", []))
        cursor = page.get("next_cursor")
        if not cursor:
            return spans


def span_id(span: Span) -> str:
    return span.get("context", {}).get("span_id", "")


def trace_id(span: Span) -> str:
    return span.get("context", {}).get("trace_id", "")


def attribute(span: Span, key: str) -> Any:
    return span.get("attributes", {}).get(key)


def children(trace: list[Span], parent: Span, name: str) -> list[Span]:
    """The spans called `name` whose parent is `parent`."""
    wanted = span_id(parent)
    return [s for s in trace if s.get("name") == name and s.get("parent_id") == wanted]


def gap(trace: list[Span], step: Span, call: Call) -> str | None:
    """What of `call` is not under the gateway's `step` span, if anything."""
    stages = [
        s
        for s in children(trace, step, call.stage)
        if attribute(s, "timing") == call.timing
    ]
    stage = f"stage span {call.stage} ({call.timing})"
    if not stages:
        return f"{stage} under {GATEWAY_STEP}"
    server = server_span_name(call)
    if not any(children(trace, s, server) for s in stages):
        return f"server span {server} under {stage}"
    return None


def gaps_in(trace: list[Span], root: Span) -> list[str]:
    """What the trace of the edge agent's step `root` lacks; empty when whole."""
    steps = children(trace, root, GATEWAY_STEP)
    if not steps:
        return [f"{GATEWAY_STEP} under {EDGE_STEP}"]
    step = steps[0]
    gaps = []
    if attribute(step, "seq") != attribute(root, "seq"):
        gaps.append(
            f"{GATEWAY_STEP} of seq {attribute(root, 'seq')} (it has {attribute(step, 'seq')})"
        )
    for calls in STEP_CALLS:
        call_gaps = [gap(trace, step, call) for call in calls]
        if all(call_gaps):
            gaps.append(f"{calls[0].service}: {' or '.join(call_gaps)}")
    return gaps


def parts_in(trace: list[Span]) -> list[str]:
    """Where a trace's spans come from: the edge agent and the gateway by
    their step spans, each backend by its server spans."""
    names = {s.get("name") for s in trace}
    parts = [
        part
        for part, span in (("edge", EDGE_STEP), ("gateway", GATEWAY_STEP))
        if span in names
    ]
    for service, grpc_service in GRPC_SERVICES.items():
        if any(str(name).startswith(f"{grpc_service}/") for name in names):
            parts.append(service)
    return parts


def seq_of(root: Span) -> int:
    seq = attribute(root, "seq")
    return int(seq) if str(seq).isdigit() else -1


def verdict(spans: list[Span]) -> tuple[bool, str]:
    """Whether some step's trace is whole, and the line that says which,
    or what the most complete one lacks."""
    traces: dict[str, list[Span]] = defaultdict(list)
    for span in spans:
        traces[trace_id(span)].append(span)
    roots = sorted(
        (s for s in spans if s.get("name") == EDGE_STEP and s.get("parent_id") is None),
        key=seq_of,
    )
    if not roots:
        names = sorted({str(s.get("name")) for s in spans})
        return (
            False,
            f"no root {EDGE_STEP} span among {len(spans)} spans (names: {names})",
        )
    checked = [(gaps_in(traces[trace_id(root)], root), root) for root in roots]
    whole = [root for gaps, root in checked if not gaps]
    if whole:
        root = whole[0]
        trace = traces[trace_id(root)]
        # The check ends at the first whole trace, so the others are counted
        # as they stand then: spans of later steps may still be on their way
        # (each service's exporter sends a batch every 5 s), and those a
        # killed replica had not sent yet never come. What they lack, most
        # often first:
        lacking = Counter(gap for gaps, _ in checked for gap in gaps).most_common(3)
        others = "; ".join(f"{count} lack {gap}" for gap, count in lacking)
        return True, (
            f"trace {trace_id(root)} ({EDGE_STEP} seq {attribute(root, 'seq')}): "
            f"{len(trace)} spans from {', '.join(parts_in(trace))}; "
            f"{len(whole)} of {len(roots)} step traces whole so far"
            + (f" ({others})" if others else "")
        )
    gaps, root = min(checked, key=lambda c: len(c[0]))
    trace = traces[trace_id(root)]
    return False, (
        f"none of {len(roots)} step traces is whole; the most complete, trace "
        f"{trace_id(root)} ({EDGE_STEP} seq {attribute(root, 'seq')}, {len(trace)} spans "
        f"from {', '.join(parts_in(trace))}), lacks {'; '.join(gaps)}"
    )


def main() -> int:
    deadline = time.monotonic() + DEADLINE_SECS
    # The last full read's finding is kept through a failed read, so the
    # verdict still names what is missing.
    found, failure = "no spans read", ""
    while True:
        try:
            whole, found = verdict(fetch_spans(deadline))
            failure = ""
        except ViewerError as error:
            whole, failure = False, f" (the last read failed: {error})"
        if whole:
            print(f"trace viewer: {found}")
            return 0
        if time.monotonic() + POLL_SECS >= deadline:
            print(
                f"trace viewer: after {DEADLINE_SECS:.0f} s, {found}{failure}",
                file=sys.stderr,
            )
            return 1
        time.sleep(POLL_SECS)


if __name__ == "__main__":
    sys.exit(main())
