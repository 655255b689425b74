"""The common settings come from the environment when no flag gives them, and a bad value
there is named as the variable, not as a flag the user never typed."""

from __future__ import annotations

import pytest

from deploy.cli import ENV_DATA_DIR, ENV_LOG_LEVEL, ENV_ROUTER, build_parser, main

TASK1 = "world_sim/tasks/ballsort/scenarios/task1.toml"


def _parse(*argv: str):
    return build_parser().parse_args(list(argv))


def test_the_environment_sets_router_data_dir_and_log_level_and_flags_win(monkeypatch):
    monkeypatch.setenv(ENV_ROUTER, "tcp/10.0.0.5:7447")
    monkeypatch.setenv(ENV_DATA_DIR, "/srv/runs")
    monkeypatch.setenv(ENV_LOG_LEVEL, "debug")
    args = _parse("robot", TASK1, "--id", "A")
    assert (args.router_endpoint, args.data_dir, args.log_level) == (
        "tcp/10.0.0.5:7447",
        "/srv/runs",
        "DEBUG",
    )
    args = _parse("robot", TASK1, "--id", "A", "--data-dir", "here", "--log-level", "ERROR")
    assert (args.data_dir, args.log_level) == ("here", "ERROR")
    assert _parse("router").log_level == "DEBUG"


def test_without_the_environment_the_defaults_hold(monkeypatch):
    for name in (ENV_ROUTER, ENV_DATA_DIR, ENV_LOG_LEVEL):
        monkeypatch.delenv(name, raising=False)
    args = _parse("hub", TASK1)
    assert (args.router_endpoint, args.data_dir, args.log_level) == (None, None, "INFO")


@pytest.mark.parametrize(
    ("name", "value"),
    [(ENV_LOG_LEVEL, "LOUD"), (ENV_ROUTER, "10.0.0.5:7447")],
)
def test_a_bad_value_in_the_environment_is_refused_by_name(monkeypatch, capsys, name, value):
    monkeypatch.setenv(name, value)
    with pytest.raises(SystemExit) as info:
        main(["check", TASK1])
    assert info.value.code == 2
    assert f"flexmlfd: error: {name}={value!r}" in capsys.readouterr().err


def test_a_bad_log_level_flag_is_refused(capsys):
    with pytest.raises(SystemExit) as info:
        main(["check", TASK1, "--log-level", "LOUD"])
    assert info.value.code == 2
    assert "argument --log-level: 'LOUD' is not one of" in capsys.readouterr().err
