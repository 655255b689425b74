"""The worked example of docs/api.md runs as written: a function teaches Task 1 through
deploy.api, over real processes, and the session ends with the summary and the table."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.fixtures.processes import REPO, free_port

pytestmark = pytest.mark.integration


@pytest.mark.slow  # teaches Task 1 to completion
def test_worked_example_teaches_task1(tmp_path):
    (example,) = re.findall(r"```python\n(.*?)```", (REPO / "docs/api.md").read_text(), re.S)
    data = tmp_path / "run"
    env = {**os.environ, "FLEXMLFD_DATA_DIR": str(data)}
    env["FLEXMLFD_ROUTER"] = f"tcp/127.0.0.1:{free_port()}"  # not the scenario's 7447
    res = subprocess.run(
        [sys.executable, "-"],
        input=example,
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert re.search(r"^phase done learning time \d+ s$", res.stdout, re.M), res.stdout
    summary = json.loads(Path(data / "summary.json").read_text())
    assert summary["teacher"]["kind"] == "function" and summary["phase"] == "done"
    for rid in ("A", "B"):
        n = summary["robots"][rid]["demonstrations"]
        assert n > 0 and f"{rid} {n} demonstrations, accuracy" in res.stdout
    rows = sum(r["demonstrations"] for r in summary["robots"].values())
    assert f"{rows} rows: ['robot', 'seq', 'demo_id'" in res.stdout
    assert "no teacher hub started" not in res.stdout  # the API prints nothing of its own
