"""The `cordvip` binary for the tests that run it: target/{release,debug}/cordvip of this
checkout (`cargo build -p cordvip`). Without one they are skipped, unless
CORDVIP_REQUIRE_BINARY=1 makes that a failure; so is a binary built before a flag a test
needs."""

import os
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest

from cordvip.sim.demos import DemoError, find_cordvip_binary

HELP_TIMEOUT_S = 60


def skip_or_fail(reason: str) -> None:
    if os.environ.get("CORDVIP_REQUIRE_BINARY") == "1":
        pytest.fail(f"CORDVIP_REQUIRE_BINARY=1 but {reason}")
    pytest.skip(f"{reason}; CORDVIP_REQUIRE_BINARY=1 makes this a failure")


@pytest.fixture(scope="session")
def cordvip_binary() -> Path:
    try:
        return find_cordvip_binary()
    except DemoError as err:
        skip_or_fail(str(err))


@pytest.fixture(scope="session")
def edge_binary_with(cordvip_binary) -> Callable[[str], Path]:
    """`check(flag)`: the binary, once `cordvip edge --help` shows it has `flag`."""
    usage = subprocess.run(
        [cordvip_binary, "edge", "--help"],
        capture_output=True,
        text=True,
        timeout=HELP_TIMEOUT_S,
        check=True,
    ).stdout

    def check(flag: str) -> Path:
        if flag not in usage:
            skip_or_fail(f"{cordvip_binary} edge has no {flag} yet (rebuild it)")
        return cordvip_binary

    return check
