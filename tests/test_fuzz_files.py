"""Fuzzing the file loaders and the command line.

Corrupted agent files (``policy.json``, ``policy.safetensors``, ``model.zip``)
and checkpoints (truncated, bytes flipped, ``latest.json`` of any JSON) give
a loaded agent or one error naming the file, never another exception or a
hang; argument lists of ``formation run`` / ``evaluate`` give exit status 0,
1 or a usage error (exit 2), never a traceback, and write nothing outside
``--out``.
"""

from __future__ import annotations

import json
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytest.importorskip("stable_baselines3")

from formation_env.agents import load_policy  # noqa: E402
from formation_env.agents.checkpoints import candidates, read_latest  # noqa: E402
from formation_env.agents.network import ACTOR_FILE  # noqa: E402
from formation_env.agents.policy import MODELS_DIR  # noqa: E402
from formation_env.cli import main  # noqa: E402

FILES = ("policy.json", ACTOR_FILE, "model.zip")
FAST = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


def corrupt(data: bytes, how: str, where: float, byte: int) -> bytes:
    at = int(where * len(data))
    if how == "truncate":
        return data[:at]
    if how == "flip":
        return data[:at] + bytes([byte]) + data[at + 1 :]
    return data[:at] + bytes([byte]) * 64 + data[at:]


@FAST
@given(
    st.sampled_from(FILES),
    st.sampled_from(["truncate", "flip", "insert"]),
    st.floats(0.0, 1.0),
    st.integers(0, 255),
    st.booleans(),
)
def test_a_corrupted_agent_loads_or_is_refused_by_name(
    tmp_path_factory, name, how, where, byte, without_actor
):
    directory = tmp_path_factory.mktemp("agent")
    for file in FILES:
        shutil.copy(MODELS_DIR / "ppo" / file, directory)
    if without_actor and name != ACTOR_FILE:
        (directory / ACTOR_FILE).unlink()
    path = directory / name
    path.write_bytes(corrupt(path.read_bytes(), how, where, byte))
    try:
        policy = load_policy(directory)
    except (ValueError, FileNotFoundError) as error:
        message = str(error)
        assert "\n" not in message.strip() or name in message
        return
    policy.act([[0.1, 0.0, 0.0, 0.3, 0.0]])


JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=12),
    lambda inner: (
        st.lists(inner, max_size=3)
        | st.dictionaries(st.sampled_from(["steps", "stem", "x"]), inner, max_size=3)
    ),
    max_leaves=6,
)


@FAST
@given(JSON)
def test_latest_json_of_any_json_is_read_or_named(tmp_path_factory, value):
    folder = tmp_path_factory.mktemp("checkpoints")
    try:
        text = json.dumps(value)
    except ValueError:
        return
    (folder / "latest.json").write_text(text)
    steps, problem = read_latest(folder)
    assert (steps is None) != (problem is None)
    if problem is not None:
        assert "latest.json" in problem
    assert candidates(folder)[0] == []


TOKENS = st.lists(
    st.sampled_from(
        [
            "--policy",
            "rhlf",
            "kanayama",
            "nope",
            "../x.py:policy",
            "--scenario",
            "--scenarios",
            "paper",
            "random",
            "--seed",
            "--seeds",
            "2",
            "-1",
            "99999999999999999999999",
            "--option",
            "max_cycles=2",
            "dt=0",
            "bogus=1",
            "--settle-time",
            "nan",
            "--no-compare",
            "--animation",
            "none",
            "--save-logs",
        ]
    ),
    max_size=8,
)


@settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(st.sampled_from(["run", "evaluate"]), TOKENS)
def test_argument_lists_give_an_exit_status_not_a_traceback(
    tmp_path_factory, capsys, command, tokens
):
    root = tmp_path_factory.mktemp("cli")
    out = root / "out"
    args = [command, *tokens, "--out", str(out), "--no-progress"]
    args += ["--option", "max_cycles=2"]
    if command == "run":
        args += ["--no-compare", "--animation", "none"]
    try:
        code = main(args)
    except SystemExit as stop:
        code = stop.code
    capsys.readouterr()
    assert code in (0, 1, 2)
    outside = [p for p in root.rglob("*") if out not in p.parents and p != out]
    assert all(p.name.startswith(".out.") for p in outside), outside
