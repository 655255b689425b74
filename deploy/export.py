"""``flexmlfd export``: a fleet's demonstrations as one table a notebook or a training
pipeline reads (Parquet through pyarrow, or CSV), from the robots' stores.

One row per stored demonstration (forgotten ones too, marked, unless ``--active``):
``robot``, ``seq``, ``demo_id``, ``kind``, ``action``, ``teacher``, ``episode``,
``sim_time``, ``wall_time``, ``edited``, then one column per state feature, named as the
scenario names it (robots with different features share the columns they have in
common; the others are empty for them). A Parquet file also carries, as schema
metadata under ``flexmlfd``, the scenario's name, each robot's feature names, declared
ranges and action names (JSON).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from protocol.errors import ConfigError
from protocol.scenario import Scenario
from robot_agent.store import DemoStore

__all__ = ["FORMATS", "export", "metadata", "table"]

FORMATS = ("parquet", "csv")
FIXED = ("robot", "seq", "demo_id", "kind", "action", "teacher", "episode", "sim_time")
FIXED += ("wall_time", "edited")


def metadata(scenario: Scenario, robots: tuple[str, ...]) -> dict[str, Any]:
    """What a reader needs besides the rows: names, ranges and actions per robot."""
    out: dict[str, Any] = {"scenario": scenario.name, "session": scenario.session, "robots": {}}
    for rid in robots:
        spec = scenario.robot(rid)
        names = scenario.state_names(rid)
        out["robots"][rid] = {
            "features": list(names),
            "ranges": {n: list(r) for n in names if (r := spec.features.range_of(n)) is not None},
            "actions": list(spec.actions.names),
        }
    return out


def _rows(scenario: Scenario, robots: tuple[str, ...], active: bool) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for rid in robots:
        path = scenario.data_path / f"robot-{rid}.sqlite"
        if not path.exists():
            raise ConfigError("robot", f"no store for robot {rid!r} at {path}")
        names = scenario.state_names(rid)
        store = DemoStore(path, names)
        try:
            for d in store.history():
                if active and d.edited == "forgotten":
                    continue
                row: dict[str, Any] = {
                    "robot": rid,
                    "seq": d.seq,
                    "demo_id": d.demo_id,
                    "kind": d.kind,
                    "action": d.action,
                    "teacher": d.teacher,
                    "episode": d.episode,
                    "sim_time": d.sim_time,
                    "wall_time": d.wall_time,
                    "edited": d.edited,
                }
                row.update(zip(names, d.state, strict=True))
                rows.append(row)
        finally:
            store.close()
    return rows


def _columns(scenario: Scenario, robots: tuple[str, ...]) -> list[str]:
    features: list[str] = []
    for rid in robots:
        features += [n for n in scenario.state_names(rid) if n not in features]
    return [*FIXED, *features]


def table(scenario: Scenario, robots: tuple[str, ...], active: bool = False):
    """The demonstrations of ``robots`` as a ``pyarrow.Table`` (the Parquet file's
    columns and schema metadata)."""
    import pyarrow as pa

    columns = _columns(scenario, robots)
    types = {"seq": pa.int64(), "episode": pa.int64(), "sim_time": pa.float64()}
    types |= {"wall_time": pa.float64(), **{n: pa.float64() for n in columns[len(FIXED) :]}}
    schema = pa.schema(
        [pa.field(c, types.get(c, pa.string())) for c in columns],
        metadata={"flexmlfd": json.dumps(metadata(scenario, robots))},
    )
    return pa.Table.from_pylist(_rows(scenario, robots, active), schema=schema)


def export(
    scenario: Scenario, robots: tuple[str, ...], fmt: str, out: Path, active: bool = False
) -> int:
    """Write the table to ``out``; returns the number of rows."""
    if fmt not in FORMATS:
        raise ConfigError("format", f"must be one of {', '.join(FORMATS)}, got {fmt!r}")
    out.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "csv":
        rows = _rows(scenario, robots, active)
        with out.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=_columns(scenario, robots), restval="")
            writer.writeheader()
            writer.writerows(rows)
        return len(rows)
    import pyarrow.parquet as pq

    demos = table(scenario, robots, active)
    pq.write_table(demos, out)
    return demos.num_rows
