"""Bad inputs at every entry point: each error says what was wrong and what is allowed.

And nothing already written is lost or half-written when a write fails.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import formation_env as fe
from formation_env import cli
from formation_env.batch import BatchedFormationEnv
from formation_env.evaluation import load_log, run_episode, save_log, write_rows
from formation_env.storage.files import (
    atomic_open,
    atomic_write_bytes,
    atomic_write_text,
)

# ------------------------------------------------------------- env options

ENV_CASES = [
    ({"scenario": 3}, "scenario must be a name"),
    ({"leader": "boss"}, r"leader must be one of \('rhlf', 'ideal', 'agent'\)"),
    ({"dt": 0}, r"dt must be a number of seconds in \(0, 1\]"),
    ({"dt": "0.1"}, r"dt must be a number of seconds in \(0, 1\]"),
    ({"max_cycles": 2.5}, "max_cycles must be None or an integer"),
    ({"max_cycles": True}, "max_cycles must be None or an integer"),
    ({"normalize_actions": "yes"}, "normalize_actions must be True or False"),
    ({"weights": (1, 2)}, r"weights must be three finite numbers \(q1, q2, q3\) >= 0"),
    ({"weights": (0.1, 0.1, -1)}, "weights must be three finite numbers"),
    ({"leader_gains": 3}, "leader_gains must be a formation_env.RHLFGains"),
    ({"pose_noise": -0.1}, r"pose_noise must be one number or 3 numbers >= 0 \(m, m"),
    ({"pose_noise": (0.1, 0.1)}, "pose_noise must be one number or 3 numbers"),
    ({"pose_noise": float("nan")}, "pose_noise must be"),
    ({"actuator_noise": "a"}, r"actuator_noise must be one number or 2 numbers"),
    ({"delay": -1}, "delay must be an integer number of control steps from 0"),
    ({"delay": 1.5}, "delay must be an integer number of control steps"),
    ({"delay": True}, "delay must be an integer"),
    ({"robot_limits": [fe.PAPER_LIMITS]}, "robot_limits must list 3 entries"),
    ({"robot_limits": "slow"}, "robot_limits must list 3 entries"),
    ({"robot_limits": [[0, 1, 2]] * 3}, r"R1 has \[0, 1, 2\]"),
    (
        {"robot_limits": [((0, 1), (-1, 1)), ((0, 1), (-1, 1)), ((1, 0), (-1, 1))]},
        "R3: input limits need v_min < v_max",
    ),
    ({"safety_radius": 0}, "safety_radius must be None \\(off\\) or a number of m > 0"),
    ({"safety_radius": "1"}, "safety_radius must be None"),
    ({"terminate_on_contact": True}, "needs safety_radius"),
    ({"terminate_on_contact": 1, "safety_radius": 0.2}, "must be True or False"),
    ({"contact_penalty": -1}, "contact_penalty must be a number >= 0"),
    ({"avoidance_distance": 0}, "avoidance_distance must be a number of m > 0"),
    ({"bogus": 1}, r"unknown option\(s\) \['bogus'\].*env's options are"),
]


@pytest.mark.parametrize(("options", "message"), ENV_CASES)
def test_bad_env_options_are_refused_with_what_is_allowed(options, message):
    with pytest.raises(ValueError, match=message):
        fe.parallel_env(**options)


@pytest.mark.parametrize(
    ("options", "message"),
    [({"pose_noise": -1}, "pose_noise must be"), ({"delay": "2"}, "delay must be")],
)
def test_bad_options_of_the_batched_env(options, message):
    with pytest.raises(ValueError, match=message):
        BatchedFormationEnv(2, "paper", **options)
    with pytest.raises(ValueError, match="unknown env option"):
        BatchedFormationEnv(2, "paper", bogus=1)


# ------------------------------------------------------ scenario definitions

SCENARIO_CASES = [
    ("straight", {"n_robots": 1}, "n_robots must be an integer from 2 to 12"),
    ("straight", {"shape": "blob"}, r"unknown shape .blob.: a shape is one name of"),
    ("straight", {"spacing": -1}, r"spacing must be a number > 0 \(m\)"),
    ("straight", {"speed": -0.3}, r"speed must be a number >= 0 \(m/s\)"),
    ("circle", {"speed": 0}, r"speed must be a number > 0 \(m/s\)"),
    ("straight", {"speed": 5.0}, "above v_max"),
    ("straight", {"duration": "x"}, r"duration must be a number > 0 \(s\)"),
    ("straight", {"graph": [[1]]}, "graph must list the leaders of R2..R3"),
    ("straight", {"graph": "ring"}, r"graph must be 'star', 'chain' or list"),
    ("straight", {"graph": [1, 2]}, r"e.g. \[\[1\], \[1, 2\]\]"),
    ("straight", {"graph": [[1], [3]]}, r"R3's leaders must be distinct robots"),
    ("straight", {"graph": [[1, 2], [1]]}, "R2's leaders must be distinct"),
    ("straight", {"graph": [[1], [1, 2, 3]]}, r"one leader \(SBOC\) or two"),
    ("straight", {"initial_poses": [[0, 0, 0]]}, r"initial_poses must be finite, of"),
    ("straight", {"initial_poses": "abc"}, r"initial_poses must be an \(n, 3\)"),
    ("straight", {"initial_poses": [[0, 0, np.nan]] * 3}, "must be finite"),
    ("straight", {"initial_noise": -1}, r"initial_noise must be two finite stds"),
    ("straight", {"initial_noise": (1,)}, "initial_noise must be two stds"),
    ("straight", {"obstacles": 5}, "obstacles must be a list of polygons"),
    ("straight", {"obstacles": [[[0, 0], [1, 0]]]}, r"obstacles\[0\] must be a list"),
    ("circle", {"radius": 0}, r"radius must be a number > 0 \(m\)"),
    ("circle", {"laps": 0}, "laps must be a number > 0"),
    ("s_curve", {"radius": -2}, "radius must be a number > 0"),
    ("random", {"speed_range": (1, 0)}, r"speed_range must be two numbers \(lo, hi\)"),
    ("random", {"max_curvature": -1}, "max_curvature must be a number >= 0"),
    ("random", {"max_switches": 1.5}, "max_switches must be a non-negative integer"),
    ("random", {"max_tries": 0}, "max_tries must be a positive integer"),
    ("random", {"noise_range": (-1, 1)}, r"noise_range must be None or two numbers"),
    ("random", {"delay_range": (0, 1.5)}, "delay_range must be None or two integers"),
    ("random", {"limit_scale_range": (0, 1)}, "limit_scale_range must be None"),
    ("paper", {"initial_poses": np.zeros((2, 3))}, r"of shape \(3, 3\)"),
    ("paper", {"obstacles": "garden"}, "obstacles must be a list of polygons"),
]


@pytest.mark.parametrize(("scenario", "options", "message"), SCENARIO_CASES)
def test_bad_scenario_definitions_are_refused(scenario, options, message):
    with pytest.raises(ValueError, match=message):
        fe.parallel_env(scenario, **options).reset(seed=0)


# ------------------------------------------------------------ CLI arguments


PAGE = str(Path(__file__).resolve().parents[1] / "README.md")
"""A page of the repository (without a ``no-such-block`` block)."""


def cli_error(capsys, argv):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--seed", "-1"], "--seed: expected an integer >= 0, got -1"),
        (["run", "--seed", "abc"], "expected an integer >= 0, got 'abc'"),
        (["run", "--scenario", "moon"], "unknown scenario 'moon'; expected one of"),
        (["run", "--option", "bad"], "expected KEY=VALUE, got 'bad'"),
        (["run", "--tolerance", "0"], "--tolerance: expected a finite number > 0"),
        (["run", "--settle-time", "nan"], "expected a finite number >= 0"),
        (["run", "--animation", "avi"], "choose from '?gif'?, '?mp4'?, '?none'?"),
        (["run", "--option", "delay=-2"], "delay must be an integer number of"),
        (["run", "--option", "foo=1"], "unknown option\\(s\\) \\['foo'\\]"),
        (["run", "--policy", "nope"], "unknown policy 'nope'.*--policy takes"),
        (["evaluate", "--policy", "rhlf", "--seeds", "0"], "--seeds must be >= 1"),
        (["evaluate", "--policy", "rhlf", "--seed-start", "-5"], "integer >= 0"),
        (
            [
                "evaluate",
                "--policy",
                "rhlf",
                "--scenarios",
                "random",
                "--option",
                "noise_range=(1, 0)",
            ],
            "noise_range must be None or two numbers",
        ),
        (["compare", "--seeds", "0"], "--seeds must be >= 1"),
        (
            ["compare", "--readme", "README.md", "--readme-block", "a b"],
            "--readme-block must be letters, digits",
        ),
        (
            ["compare", "--readme", PAGE, "--readme-block", "no-such-block"],
            "README.md has no '<!-- no-such-block:start -->'",
        ),
        (["train", "--timesteps", "0", "--out", "x"], "--timesteps must be a positive"),
        (["bogus"], "invalid choice: 'bogus'"),
    ],
)
def test_bad_cli_arguments_say_what_is_allowed(capsys, argv, message):
    assert __import__("re").search(message, cli_error(capsys, argv))


def test_a_refused_cli_run_writes_nothing_and_keeps_what_was_there(tmp_path, capsys):
    from formation_env.storage.output_folder import MARKER, write_marker

    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.json").write_text("previous results")
    write_marker(out, "formation run", ["metrics.json"])  # an earlier run's
    err = cli_error(
        capsys,
        ["run", "--out", str(out), "--option", "pose_noise=-1", "--no-compare"],
    )
    assert "pose_noise must be" in err
    assert (out / "metrics.json").read_text() == "previous results"
    assert sorted(os.listdir(out)) == [MARKER, "metrics.json"]
    afile = tmp_path / "file"
    afile.write_text("x")
    assert "is a file" in cli_error(capsys, ["run", "--out", str(afile)])


# ------------------------------------------------------------- policy files


def test_corrupt_policy_files_are_refused(tmp_path):
    pytest.importorskip("stable_baselines3")
    from formation_env.agents import load_policy
    from formation_env.agents.policy import MODELS_DIR

    shipped = MODELS_DIR / "ppo"
    cases = {
        "not json": ("{not json", None, "is not a valid policy file"),
        "a list": ("[1, 2]", None, "must hold a JSON object"),
        "unknown key": ('{"kind": "ppo", "gain": 3}', None, "unknown key"),
        "bad kind": ('{"kind": "dqn"}', None, "unknown agent kind 'dqn'; the kinds"),
        "nan stats": ('{"obs_var": [1, 1, NaN, 1, 1]}', None, "must be finite"),
        "negative var": ('{"obs_var": [1, 1, -1, 1, 1]}', None, "obs_var must be"),
        "short stats": ('{"obs_mean": [0, 0]}', None, "must have 5 entries"),
        "corrupt zip": (None, b"PK\x03\x04 garbage", "not a loadable PPO model"),
        "empty zip": (None, b"", "not a loadable PPO model"),
    }
    for name, (head, model, message) in cases.items():
        directory = tmp_path / name.replace(" ", "_")
        directory.mkdir()
        (directory / "policy.json").write_text(
            head if head is not None else (shipped / "policy.json").read_text()
        )
        (directory / "model.zip").write_bytes(
            model if model is not None else (shipped / "model.zip").read_bytes()
        )
        with pytest.raises(ValueError, match=message):
            load_policy(directory)
        with pytest.raises(ValueError, match="cannot load the trained agent"):
            fe.evaluation.resolve_policy(str(directory))
    (tmp_path / "missing").mkdir()
    with pytest.raises(FileNotFoundError, match="is not a trained agent: no"):
        load_policy(tmp_path / "missing")


# -------------------------------------------------------------- config YAML


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("learning_rate: 3e-4\n", r"learning_rate must be a number > 0.*3\.0e-4"),
        ("gamma: 1.5\n", "gamma must be a number > 0 and <= 1"),
        ("n_steps: 0\n", "n_steps must be a positive integer"),
        ("net_arch: 64\n", r"net_arch must be a list, e\.g\. \[64, 64\], got 64"),
        ("net_arch: [64, -1]\n", "net_arch must be a list of positive layer widths"),
        ("norm_reward: maybe\n", "norm_reward must be true or false"),
        ("scenario_options: [1]\n", "scenario_options must be a mapping"),
        ("kind: dqn\n", "policy kind must be"),
        ("epochs: 3\n", r"unknown key\(s\) \['epochs'\]; the keys are"),
        ("- 1\n- 2\n", "must hold a mapping"),
        ("key: [unclosed\n", "cannot read the config"),
    ],
)
def test_bad_config_files_are_refused(tmp_path, text, message):
    pytest.importorskip("yaml")
    from formation_env.agents.training import TrainConfig

    path = tmp_path / "config.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        TrainConfig.from_yaml(path)


# ------------------------------------------------------ logs, atomic writes


def test_corrupt_logs_are_refused(tmp_path):
    bad = tmp_path / "log.json"
    bad.write_text('{"policy": "x"')
    with pytest.raises(ValueError, match="is not a JSON episode log"):
        load_log(bad)
    bad.write_text('{"policy": "x"}')
    with pytest.raises(ValueError, match="not an episode log written by save_log"):
        load_log(bad)


def test_a_failed_write_keeps_the_previous_file_whole(tmp_path):
    target = tmp_path / "results.json"
    atomic_write_text(target, "old")
    with pytest.raises(RuntimeError):
        with atomic_open(target) as file:
            file.write("new, half")
            raise RuntimeError("disk full")
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["results.json"]  # no temporary left behind
    atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"new"
    assert oct(target.stat().st_mode & 0o777) != oct(0o600)  # not mkstemp's mode
    with pytest.raises(ValueError, match="mode 'w' or 'wb'"):
        with atomic_open(target, "a"):
            pass


def test_unwritable_rows_and_logs_leave_the_old_files(tmp_path):
    stem = tmp_path / "metrics"
    write_rows([{"J": 1.0}], stem)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with pytest.raises(TypeError):
        write_rows([{"J": object()}], stem)  # not JSON: refused before writing
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    rhlf = fe.evaluation.builtin_policy("rhlf")
    log = run_episode(rhlf, env_options={"max_cycles": 5})
    save_log(log, tmp_path / "log")
    saved = (tmp_path / "log.json").read_bytes()
    log.realism = {"bad": object()}
    with pytest.raises(TypeError):
        save_log(log, tmp_path / "log")
    assert (tmp_path / "log.json").read_bytes() == saved
    assert len(load_log(tmp_path / "log.json").action) == 5


def test_a_shape_is_one_name():
    for shape in (["wedge"], 3, "moon", None):
        with pytest.raises(ValueError, match=r"unknown shape .*a shape is one name of"):
            fe.parallel_env("straight", shape=shape)


def test_start_poses_far_out_are_refused_not_overflowed():
    poses = [[1.0, 1.0, 0.0], [0.0, 3e38 * 10, 0.0], [1.0, 0.0, 0.0]]
    with pytest.raises(ValueError, match=r"initial_poses must lie within 1e\+06 m"):
        fe.parallel_env("paper", initial_poses=poses)
