"""Output files: one per (policy, scenario, seed), safe names under --out, a manifest;
a failing episode named, the finished ones kept; policies held to their interface."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from formation_env.cli import main
from formation_env.cli.outputs import distinct_names, safe_name

POLICY_FILE = """
from formation_env.baselines import RHLFPolicy

policy = RHLFPolicy()
"""

BROKEN_FILE = """
class Broken:
    def act(self, obs):
        raise RuntimeError("boom")

policy = Broken()
"""


def files_outside(root, before):
    return sorted(set(root.rglob("*")) - before)


def test_safe_names_stay_in_their_directory_and_stay_distinct():
    assert safe_name("../x.py:policy") == "x-py-policy"
    assert safe_name("/abs/agent") == "abs-agent"
    assert safe_name("...") == "unnamed"
    names = distinct_names(["a/b", "a:b", "a.b", "ppo"])
    assert len(set(names.values())) == 4
    assert all("/" not in n and "." not in n for n in names.values())


def test_evaluate_writes_one_log_per_episode_under_out(tmp_path, monkeypatch, capsys):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    (work / "my_policy.py").write_text(POLICY_FILE)
    absolute = f"{work / 'my_policy.py'}:policy"
    out = work / "out"
    before = set(tmp_path.rglob("*"))
    code = main(
        ["evaluate", "--policy", "my_policy.py:policy", absolute, "--scenarios"]
        + ["paper", "random", "--seeds", "3", "--save-logs", "--no-progress"]
        + ["--option", "max_cycles=3", "--out", str(out)]
    )
    assert code == 0
    written = files_outside(tmp_path, before)
    assert all(out in p.parents or p == out for p in written), written  # no lock left
    manifest = json.loads((out / "logs" / "manifest.json").read_text())
    assert len(manifest) == 2 * 2 * 3
    assert len({entry["csv"] for entry in manifest}) == 12
    assert len(list((out / "logs").glob("*.csv"))) == 12
    assert {entry["policy"] for entry in manifest} == {"my_policy.py:policy", absolute}


def test_a_failing_policy_is_named_and_the_rest_is_kept(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.py").write_text(BROKEN_FILE)
    out = tmp_path / "out"
    code = main(
        ["evaluate", "--policy", "rhlf", "bad.py:policy", "--seeds", "2"]
        + ["--no-progress", "--option", "max_cycles=3", "--out", str(out)]
    )
    assert code == 1
    err = capsys.readouterr().err
    assert "bad.py:policy on paper seed 0 failed: RuntimeError: boom" in err
    assert "bad.py:policy on paper seed 1 failed" in err
    metrics = json.loads((out / "metrics.json").read_text())
    assert {row["policy"] for row in metrics} == {"rhlf"}
    failures = json.loads((out / "failures.json").read_text())
    assert [(f["policy"], f["seed"]) for f in failures] == [
        ("bad.py:policy", 0),
        ("bad.py:policy", 1),
    ]


class Returns:
    """A policy returning a fixed kind of value, whatever the observations."""

    def __init__(self, make):
        self.make = make

    def act(self, obs):
        return self.make(np.asarray(obs))


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (
            lambda obs: np.zeros((2, obs.shape[0])),
            r"shape \(3, 2\).*got shape \(2, 3\)",
        ),
        (lambda obs: np.zeros(obs.shape[0] * 2), r"got shape \(6,\)"),
        (lambda obs: None, "got None"),
        (lambda obs: np.full((obs.shape[0], 2), np.nan), "finite entries"),
        (lambda obs: np.full((obs.shape[0], 2), "0.1"), "got dtype <U3"),
        (lambda obs: np.ones((obs.shape[0], 2), dtype=bool), "got dtype bool"),
        (lambda obs: np.ma.zeros((obs.shape[0], 2)), "masked array"),
    ],
)
def test_a_policy_is_held_to_the_shape_and_kind_the_interface_states(make, message):
    from formation_env.evaluation import run_episode

    with pytest.raises(ValueError, match=message) as error:
        run_episode(Returns(make), "random", 0, {"n_robots": 4}, name="mine")
    assert "act must return" in str(error.value)


# ----------------------------------------------- the AEC form, item 15 and 18


@pytest.mark.parametrize(
    "bad", [[np.nan, 0.0], ["0.1", "0.0"], [True, False], np.ma.array([0.1, 0.0])]
)
def test_the_aec_form_refuses_a_bad_action_at_its_step(bad):
    import formation_env as fe

    env = fe.env(scenario="paper")
    env.reset(seed=0)
    first = env.agent_selection
    with pytest.raises(ValueError, match=f"action of {first}"):
        env.step(bad)
    # the env is unchanged: the same agent acts next, and valid steps go on
    assert env.agent_selection == first
    for _ in range(2 * len(env.agents)):
        env.step(np.array([0.1, 0.0]))
    assert env.agents


@pytest.mark.parametrize("bad", [["0.1", "0.0"], [True, False]])
def test_the_parallel_form_refuses_strings_and_booleans(bad):
    import formation_env as fe

    env = fe.parallel_env(scenario="paper")
    env.reset(seed=0)
    actions = {a: np.array([0.1, 0.0]) for a in env.agents}
    actions[env.agents[-1]] = bad
    with pytest.raises(ValueError, match=f"action of {env.agents[-1]}"):
        env.step(actions)


# ------------------------------------------------------------- sizes, item 13


@pytest.mark.parametrize(
    ("scenario", "options", "message"),
    [
        ("paper", {"dt": 1e-6}, "dt=1e-06 s is 70,471,976 control steps"),
        ("random", {"duration": 1e6}, "duration 1e\\+06 s at dt=0.1 s"),
    ],
)
def test_an_episode_too_long_is_refused_before_allocating(scenario, options, message):
    import time

    import formation_env as fe

    started = time.perf_counter()
    with pytest.raises(ValueError, match=message) as error:
        fe.parallel_env(scenario, **options).reset(seed=0)
    assert "the limit is 1,000,000" in str(error.value)
    assert time.perf_counter() - started < 5.0


def test_a_batch_too_large_is_refused_by_name():
    from formation_env.batch import BatchedFormationEnv

    with pytest.raises(ValueError, match=r"num_formations must be an integer in \[1, "):
        BatchedFormationEnv(100_000_000, "random")


# ---------------------------------------------------- one run per --out, item 5

RUN = ["run", "--policy", "rhlf", "--scenario", "paper", "--no-compare"]
RUN += ["--animation", "none", "--no-progress", "--option", "max_cycles=5"]


def test_a_run_replaces_an_earlier_runs_files_whole(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "out"
    first = [w for w in RUN if w != "--no-compare"] + ["--compare", "kanayama"]
    assert main([*first, "--out", str(out)]) == 0
    assert (out / "comparison.csv").is_file()
    assert main([*RUN, "--out", str(out)]) == 0
    assert not (out / "comparison.csv").exists()  # no mixing with the earlier run
    assert "rhlf" in (out / "metrics.csv").read_text()
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no lock, no staging


def test_a_late_failure_leaves_out_as_it_was(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    import formation_env.evaluation.plotting as plotting

    out = tmp_path / "out"
    assert main([*RUN, "--out", str(out)]) == 0
    before = {p: p.read_bytes() for p in out.iterdir()}

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(plotting, "save_figures", broken)
    with pytest.raises(SystemExit):
        main([*RUN, "--out", str(out)])
    assert {p: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_a_second_run_on_the_same_out_is_refused(tmp_path, capsys):
    from formation_env.storage.output_folder import folder_lock

    out = tmp_path / "out"
    with folder_lock(out, "formation run"):
        with pytest.raises(SystemExit):
            main([*RUN, "--out", str(out)])
    assert "in use by another command (formation run, pid" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # the lock file went with the lock


def test_bad_output_places_are_one_line_errors(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(SystemExit):
        main([*RUN, "--out", str(afile / "sub")])
    assert "is inside a file" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*RUN, "--out", str(tmp_path / "out"), "--figures-dir", str(afile)])
    assert "--figures-dir" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------ clear messages, item 18


def test_a_policy_file_with_a_syntax_error_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.py").write_text("def f(:\n")
    with pytest.raises(SystemExit):
        main(["run", "--policy", "bad.py:f", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert "bad.py' has a syntax error at line 1" in err and "Traceback" not in err


def test_huge_seed_counts_and_noise_are_refused_by_name(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["evaluate", "--policy", "rhlf", "--seeds", "9" * 23])
    assert "--seeds must be >= 1 and <= 1,000,000" in capsys.readouterr().err
    import formation_env as fe

    with pytest.raises(ValueError, match="pose_noise must be .* and <= 1000"):
        fe.parallel_env("paper", pose_noise=1e300)


def test_a_config_with_a_key_given_twice_is_refused(tmp_path):
    pytest.importorskip("yaml")
    from formation_env.agents.training import TrainConfig

    path = tmp_path / "twice.yaml"
    path.write_text("n_steps: 16\nn_epochs: 1\nn_steps: 32\n")
    with pytest.raises(ValueError, match="duplicate key 'n_steps'"):
        TrainConfig.from_yaml(path)


def test_compare_keeps_every_figure_under_out(tmp_path):
    pytest.importorskip("matplotlib")
    from formation_env.baselines import RHLFPolicy
    from formation_env.evaluation.comparison import compare

    agent = tmp_path / "agent"
    agent.mkdir()
    out = tmp_path / "out"
    policies = {"rhlf": RHLFPolicy(), str(agent): RHLFPolicy(), "my:p": RHLFPolicy()}
    result = compare(policies, out, n_seeds=1)
    assert list(agent.iterdir()) == []
    assert all(out in Path(p).parents for p in result.files), result.files
    assert (out / "paper" / "rhlf").is_dir() and (out / "paper" / "my-p").is_dir()


def test_evaluate_names_the_failing_episode_in_the_api():
    from formation_env.evaluation import evaluate

    class Broken:
        def act(self, obs):
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom") as error:
        evaluate({"mine": Broken()}, ["paper"], [4], {"max_cycles": 2})
    assert "in the episode of mine on paper, seed 4" in error.value.__notes__
    result = evaluate(
        {"mine": Broken()}, ["paper"], [4], {"max_cycles": 2}, keep_going=True
    )
    assert result.failures == [
        {
            "policy": "mine",
            "scenario": "paper",
            "seed": 4,
            "error": "RuntimeError: boom",
        }
    ]


def test_run_names_a_policy_returning_a_bad_action(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "nan.py").write_text(
        "import numpy as np\n\nclass P:\n    def act(self, obs):\n"
        "        return np.full((len(obs), 2), np.nan)\n\npolicy = P()\n"
    )
    out = tmp_path / "out"
    with pytest.raises(SystemExit):
        main([*RUN, "--policy", "nan.py:policy", "--out", str(out)])
    err = capsys.readouterr().err
    assert "nan.py:policy on paper seed 0 failed" in err and "finite" in err
    assert not out.exists()


def test_evaluate_replaces_its_out_whole_and_holds_the_lock(tmp_path):
    from formation_env.storage.output_folder import folder_lock

    out = tmp_path / "e"
    argv = ["evaluate", "--policy", "rhlf", "--out", str(out)]
    argv += ["--option", "max_cycles=5", "--no-progress"]
    assert main([*argv, "--save-logs"]) == 0
    assert (out / "logs").is_dir()
    assert main(argv) == 0
    assert not (out / "logs").exists()  # no mixing with an older run
    assert (out / "metrics.json").is_file() and (out / "summary.json").is_file()
    with folder_lock(out, "a test"):
        with pytest.raises(SystemExit):  # a second writer is refused
            main(argv)
    assert (out / "metrics.json").is_file()


def test_compare_replaces_its_out_whole(tmp_path):
    out = tmp_path / "c"
    argv = ["compare", "--policy", "rhlf", "--seeds", "1", "--no-progress"]
    assert main(argv + ["--out", str(out), "--seed-start", "7"]) == 0
    first = (out / "random_metrics.json").read_text()
    assert main(argv + ["--out", str(out)]) == 0
    assert (out / "random_metrics.json").read_text() != first
    assert (out / "comparison.md").is_file()
    with pytest.raises(SystemExit):  # its optimum would be replaced with it
        main(argv + ["--out", str(out), "--optimum", str(out / "optimum")])
