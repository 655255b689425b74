"""The worked example of docs/tasks.md runs as written: a task added without touching
the package (own oracle module, own scenario file) is learned."""

from __future__ import annotations

import re
import sys
from pathlib import Path

from protocol.scenario import load_scenario
from tests.fixtures.harness import memory_session, oracle_accuracy


def _blocks(lang: str) -> list[str]:
    text = Path("docs/tasks.md").read_text()
    return re.findall(rf"```{lang}\n(.*?)```", text, flags=re.S)


def test_worked_example_learns(tmp_path, monkeypatch):
    (module,) = _blocks("python")
    scenario = next(b for b in _blocks("toml") if 'name = "feeder"' in b)
    (tmp_path / "mytask.py").write_text(module)
    (tmp_path / "feeder.toml").write_text(scenario)
    monkeypatch.syspath_prepend(str(tmp_path))
    sc = load_scenario(tmp_path / "feeder.toml", data_dir=str(tmp_path / "data"))
    s = memory_session(tmp_path, scenario=sc)
    try:
        assert s.run_until(lambda: s.hub.phase == "done", max_sim_time=1500), s.hub.summary()
        summary = s.hub.summary()
        assert all(r["learned"] for r in summary["robots"].values())
        assert all(a >= 0.95 for a in oracle_accuracy(s).values()), oracle_accuracy(s)
    finally:
        s.close()
        sys.modules.pop("mytask", None)
