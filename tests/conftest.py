"""Shared fixtures: CLI subprocesses and unique session names (helpers: tests/fixtures)."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import settings

from tests.fixtures.processes import Processes

# CI runs the property tests on a fixed sequence of examples, so a run is repeatable and a
# new counter-example is found by someone exploring, not by the landing check:
# HYPOTHESIS_PROFILE=explore draws fresh examples (and prints how to reproduce a failure).
settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture
def processes(tmp_path: Path) -> Iterator[Processes]:
    logdir = tmp_path / "proc-logs"
    logdir.mkdir()
    procs = Processes(logdir)
    yield procs
    procs.stop_all()


@pytest.fixture
def session_name() -> str:
    return f"t{os.getpid()}-{uuid.uuid4().hex[:8]}"
