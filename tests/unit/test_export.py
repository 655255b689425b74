"""``flexmlfd export``: the demonstrations of real SQLite stores as Parquet and CSV, read
back with pyarrow and the csv module, value for value."""

from __future__ import annotations

import csv
import json

import pyarrow.parquet as pq

from deploy.cli import main
from protocol.scenario import load_scenario
from robot_agent.store import DemoStore

TASK1 = "world_sim/tasks/ballsort/scenarios/task1.toml"


def _stores(tmp_path):
    sc = load_scenario(TASK1, data_dir=str(tmp_path))
    written = {}
    for rid, n in (("A", 5), ("B", 3)):
        store = DemoStore(tmp_path / f"robot-{rid}.sqlite", sc.state_names(rid))
        for i in range(n):
            state = (10.0 * i + 0.25, 20.0, 200.0 - i)
            store.add(f"{rid}-{i}", "request", "SortLeft", state, 1.5 * i, i, "hub", i // 2)
        store.edit("e1", "forget", f"{rid}-1", "", 9.0, "hub")
        written[rid] = store.history()
        store.close()
    return sc, written


def test_parquet_round_trip_has_every_row_named_columns_and_metadata(tmp_path, capsys):
    sc, written = _stores(tmp_path)
    out = tmp_path / "demos.parquet"
    assert main(["export", TASK1, "--data-dir", str(tmp_path), "--out", str(out)]) == 0
    assert "wrote 8 demonstration(s) of A, B" in capsys.readouterr().out
    table = pq.read_table(out)
    assert table.num_rows == sum(len(rows) for rows in written.values())
    assert table.column_names[:10] == [
        "robot", "seq", "demo_id", "kind", "action", "teacher", "episode", "sim_time",
        "wall_time", "edited",
    ]  # fmt: skip
    assert table.column_names[10:] == list(sc.state_names("A"))
    rows = table.to_pylist()
    for row in rows:
        stored = next(d for d in written[row["robot"]] if d.demo_id == row["demo_id"])
        assert (row["seq"], row["action"], row["episode"], row["edited"]) == (
            stored.seq, stored.action, stored.episode, stored.edited,
        )  # fmt: skip
        assert tuple(row[n] for n in sc.state_names(row["robot"])) == stored.state
        assert row["sim_time"] == stored.sim_time and row["teacher"] == "hub"
    assert [r["edited"] for r in rows if r["demo_id"] == "A-1"] == ["forgotten"]
    meta = json.loads(table.schema.metadata[b"flexmlfd"])
    assert meta["scenario"] == sc.name
    assert meta["robots"]["A"]["ranges"]["R"] == [0.0, 255.0]
    assert meta["robots"]["B"]["actions"] == list(sc.robot("B").actions.names)


def test_csv_export_of_one_robot_without_the_forgotten(tmp_path):
    sc, written = _stores(tmp_path)
    out = tmp_path / "b.csv"
    argv = ["export", TASK1, "--data-dir", str(tmp_path), "--robot", "B", "--format", "csv"]
    assert main([*argv, "--out", str(out), "--active"]) == 0
    with out.open() as f:
        rows = list(csv.DictReader(f))
    active = [d for d in written["B"] if d.edited != "forgotten"]
    assert [r["demo_id"] for r in rows] == [d.demo_id for d in active]
    assert [float(rows[0][n]) for n in sc.state_names("B")] == list(active[0].state)


def test_export_names_a_robot_without_a_store(tmp_path, capsys):
    assert main(["export", TASK1, "--data-dir", str(tmp_path), "--robot", "A"]) == 2
    assert "no store for robot 'A'" in capsys.readouterr().err
