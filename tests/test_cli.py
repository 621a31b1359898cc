"""The ``formation`` command and the ``--policy`` resolver."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from formation_env.baselines import KanayamaPolicy, RHLFPolicy
from formation_env.cli import COMPARED, main
from formation_env.evaluation import (
    BUILTIN_POLICIES,
    NAMED_POLICIES,
    SHIPPED_AGENTS,
    resolve_policy,
)
from formation_env.policy import Policy, as_policy

ROOT = Path(__file__).resolve().parent.parent
SHORT = ["--option", "max_cycles=40"]


@pytest.fixture
def in_repo(monkeypatch):
    """Run from the repository root, as a user would (``tests.example_policy``)."""
    monkeypatch.chdir(ROOT)
    monkeypatch.setattr(sys, "path", list(sys.path))


# ---------------------------------------------------------------- resolver


def test_builtin_policies():
    for name in ("rhlf", "rhlf-rh", "kanayama"):
        assert isinstance(resolve_policy(name), Policy)
    assert isinstance(resolve_policy("rhlf"), RHLFPolicy)
    assert resolve_policy("rhlf").mode == "feedback"
    assert resolve_policy("rhlf-rh").mode == "receding-horizon"
    assert isinstance(resolve_policy("kanayama"), KanayamaPolicy)


@pytest.mark.parametrize(
    "spec",
    [
        "tests.example_policy:policy",
        "tests.example_policy:CautiousPolicy",
        "tests.example_policy:make_policy",
        "tests/example_policy.py:policy",
    ],
)
def test_module_attribute_objects_and_factories(in_repo, spec):
    policy = resolve_policy(spec)
    obs = np.array([[0.1, 0.05, 0.1, 0.2, 0.0], [0.0, 0.0, 0.0, 0.3, 0.1]])
    actions = policy.act(obs)
    assert actions.shape == (2, 2)
    np.testing.assert_allclose(actions[1], [0.3, 0.1])  # zero error: the reference
    as_dict = policy({"robot_2": obs[0], "robot_3": obs[1]})
    np.testing.assert_allclose(as_dict["robot_3"], [0.3, 0.1], rtol=1e-6)


def test_module_attribute_dict_function(in_repo):
    policy = resolve_policy("tests.example_policy:dict_policy")
    obs = np.array([[1.0, 2.0, 0.5, 0.25, -0.125]])
    np.testing.assert_allclose(policy.act(obs), [[0.25, -0.125]])


def test_as_policy_wraps_an_act_only_object():
    class ActOnly:
        def __init__(self):
            self.resets = 0

        def act(self, obs):
            return np.asarray(obs)[..., 3:5]

        def reset(self):
            self.resets += 1

    inner = ActOnly()
    policy = as_policy(inner)
    out = policy({"robot_2": np.array([0, 0, 0, 0.3, 0.1])})
    np.testing.assert_allclose(out["robot_2"], [0.3, 0.1], rtol=1e-6)
    policy.reset()
    assert inner.resets == 1


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("bogus-policy", "rhlf, rhlf-rh, kanayama"),
        ("tests.example_policy:not_a_policy", "not a policy"),
        ("tests.example_policy:missing", "no attribute"),
        ("no_such_module_xyz:policy", "cannot import"),
        ("missing.py:policy", "does not exist"),
    ],
)
def test_bad_policies_list_what_is_allowed(in_repo, spec, message):
    with pytest.raises(ValueError, match=message):
        resolve_policy(spec)


def test_a_path_is_a_trained_agent(tmp_path, monkeypatch):
    from formation_env.evaluation import policies

    loaded = []

    def load_policy(path, trust_pickles):
        loaded.append((path, trust_pickles))
        return KanayamaPolicy()

    monkeypatch.setattr(policies, "load_agent", load_policy)
    policy = resolve_policy(str(tmp_path))
    assert loaded == [(str(tmp_path), False)]
    np.testing.assert_allclose(policy.act(np.array([0, 0, 0, 0.3, 0.1])), [0.3, 0.1])

    def broken(path, trust_pickles):
        raise FileNotFoundError(f"{path} is not a trained agent: no policy.json")

    monkeypatch.setattr(policies, "load_agent", broken)
    with pytest.raises(ValueError, match="cannot load the trained agent"):
        resolve_policy(str(tmp_path))


def test_every_named_policy_names_an_importable_factory():
    # The table is module:attribute strings: no import statement checks them.
    for name, entry in NAMED_POLICIES.items():
        module, _, attribute = entry.factory.partition(":")
        factory = getattr(importlib.import_module(module), attribute, None)
        assert callable(factory), f"{name}: {entry.factory} is not importable"
    assert set(BUILTIN_POLICIES) | set(SHIPPED_AGENTS) == set(NAMED_POLICIES)


# --------------------------------------------------------------------- CLI


def test_run_writes_figures_metrics_and_comparison(tmp_path, capsys):
    out, figures = tmp_path / "run", tmp_path / "figures"
    code = main(
        ["run", "--scenario", "paper", "--out", str(out), "--figures-dir", str(figures)]
        + SHORT
    )
    assert code == 0
    for name in (
        "log.csv",
        "log.json",
        "metrics.csv",
        "metrics.json",
        "comparison.csv",
        "comparison.json",
        "timing.json",
        "animation.gif",
        "fig6_paths.png",
        "fig7_formation.png",
        "fig8_formation_errors.png",
    ):
        assert (out / name).stat().st_size > 0, name
    assert sorted(p.name for p in figures.iterdir()) == [
        "fig6_paths.png",
        "fig7_formation.png",
        "fig8_formation_errors.png",
    ]
    comparison = json.loads((out / "comparison.json").read_text())
    assert [row["policy"] for row in comparison] == list(COMPARED)
    assert COMPARED[:3] == ("rhlf", "rhlf-rh", "kanayama")
    metrics = json.loads((out / "metrics.json").read_text())
    assert comparison[0]["J total"] == metrics[-1]["J"]
    printed = capsys.readouterr().out
    assert "comparison on paper" in printed and "robot_3" in printed


def test_run_with_a_user_policy(in_repo, tmp_path, capsys):
    out = tmp_path / "user"
    code = main(
        [
            "run",
            "--policy",
            "tests.example_policy:make_policy",
            "--scenario",
            "straight",
            "--out",
            str(out),
            "--no-compare",
            "--animation",
            "none",
            "--compare",
            "kanayama",
        ]
        + SHORT
    )
    assert code == 0
    assert not (out / "animation.gif").exists()
    comparison = json.loads((out / "comparison.json").read_text())
    assert [row["policy"] for row in comparison] == [
        "tests.example_policy:make_policy",
        "kanayama",
    ]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics[0]["policy"] == "tests.example_policy:make_policy"
    assert "tests.example_policy:make_policy on straight" in capsys.readouterr().out


def test_evaluate_prints_a_table_and_writes_files(in_repo, tmp_path, capsys):
    out = tmp_path / "eval"
    argv = [
        "evaluate",
        "--policy",
        "rhlf",
        "kanayama",
        "tests.example_policy:policy",
        "--scenarios",
        "random",
        "straight",
        "--seeds",
        "2",
        "--out",
        str(out),
        "--save-logs",
    ] + SHORT
    assert main([*argv, "--benchmark"]) == 0
    printed = capsys.readouterr().out
    assert "ms/step" in printed and "tests.example_policy:policy" in printed
    assert "time per control step, 3 robots" in printed
    rows = json.loads((out / "metrics.json").read_text())
    assert len(rows) == 3 * 2 * 2 * 3  # policies x scenarios x seeds x (2 + total)
    summary = json.loads((out / "summary.json").read_text())
    assert {r["episodes"] for r in summary} == {2}
    assert (out / "logs" / "kanayama_random_1.csv").exists()
    # the same seeds give the same numbers
    assert main(argv) == 0
    assert json.loads((out / "metrics.json").read_text()) == rows


def test_run_without_comparison(tmp_path):
    out = tmp_path / "alone"
    argv = ["run", "--policy", "kanayama", "--out", str(out), "--no-compare"]
    assert main([*argv, "--animation", "none", *SHORT]) == 0
    assert not (out / "comparison.csv").exists()
    assert (out / "fig7_formation.png").exists()


def test_bad_policy_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as error:
        main(["evaluate", "--policy", "bogus", "--seeds", "1"])
    assert error.value.code == 2
    assert "rhlf, rhlf-rh, kanayama" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        ([], ["run", "evaluate", "rhlf-rh", "paper"]),
        (["run"], ["--policy", "--scenario", "--out", "--compare", "--figures-dir"]),
        (["evaluate"], ["--policy", "--scenarios", "--seeds", "--save-logs"]),
    ],
)
def test_help_explains_every_option(argv, words, capsys):
    with pytest.raises(SystemExit) as error:
        main([*argv, "--help"])
    assert error.value.code == 0
    text = capsys.readouterr().out
    for word in words:
        assert word in text


def test_console_script_is_installed():
    script = Path(sys.executable).with_name("formation")
    if not script.exists():
        pytest.skip("the formation console script is not installed in this venv")
    result = subprocess.run(
        [str(script), "--help"], capture_output=True, text=True, check=True
    )
    assert "evaluate" in result.stdout


def test_python_m_runs_the_command():
    result = subprocess.run(
        [sys.executable, "-m", "formation_env.cli", "evaluate", "--help"],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    assert "--save-logs" in result.stdout


def test_every_kind_names_an_importable_loader_trainer_and_exporter():
    # The table is module:attribute strings: no import statement checks them.
    from formation_env.agents.kinds import KINDS, _attribute

    for kind in KINDS.values():
        for target in (kind.load, kind.train, kind.export):
            if target is not None:
                assert callable(_attribute(target)), f"{kind.name}: {target}"


def test_version(capsys):
    import formation_env

    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"formation {formation_env.__version__}"


def test_install_hints_work_from_a_clone():
    from formation_env.extras import EXTRAS, install_hint, missing, require

    root = Path(__file__).resolve().parent.parent
    assert install_hint("plots") == f'pip install -e ".[plots]" (in {root})'
    assert missing("numpy", "no_such_module_here") == ["no_such_module_here"]
    with pytest.raises(
        ImportError, match=r"NMPC needs no_such_module_here \(the mpc extra\)"
    ):
        require("mpc", "no_such_module_here", what="NMPC")
    import tomllib

    pyproject = tomllib.loads(
        (Path(__file__).resolve().parent.parent / "pyproject.toml").read_text()
    )
    extras = set(pyproject["project"]["optional-dependencies"])
    assert set(EXTRAS) <= extras


def test_install_hints_match_how_the_package_was_installed(tmp_path):
    from formation_env.extras import DISTRIBUTION, source_tree

    wheel = tmp_path / "lib" / "python3.11" / "site-packages" / "formation_env"
    clone = tmp_path / "my clone" / "formation_env"
    other = tmp_path / "other" / "formation_env"
    for package in (wheel, clone, other):
        package.mkdir(parents=True)
    project = f'[project]\nname = "{DISTRIBUTION}"\n'
    (clone.parent / "pyproject.toml").write_text(project)
    (other.parent / "pyproject.toml").write_text('[project]\nname = "another"\n')
    assert source_tree(wheel) is None
    assert source_tree(clone) == clone.parent
    assert source_tree(other) is None


def test_run_checks_its_extras_before_it_starts(tmp_path, monkeypatch, capsys):
    import formation_env.extras

    monkeypatch.setattr(
        formation_env.extras,
        "missing",
        lambda *modules: [m for m in modules if m == "imageio_ffmpeg"],
    )
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exit_info:
        main(["run", "--policy", "rhlf", "--out", str(out), "--animation", "mp4"])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err
    assert "--animation mp4 needs imageio_ffmpeg (the video extra)" in error
    assert 'pip install -e ".[video]"' in error
    assert not out.exists()  # refused before anything was written


def test_run_without_matplotlib_names_the_plots_extra_alone(
    tmp_path, monkeypatch, capsys
):
    import formation_env.extras

    monkeypatch.setattr(
        formation_env.extras,
        "missing",
        lambda *modules: [m for m in modules if m == "matplotlib"],
    )
    out = tmp_path / "run"
    argv = ["run", "--policy", "rhlf", "--out", str(out), "--animation", "none"]
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    error = capsys.readouterr().err
    assert "formation run's figures (Figs. 6-8) needs matplotlib (the plots" in error
    assert "--animation none)" not in error  # it would not help
    assert not out.exists()


def test_a_policy_file_without_its_attribute_gets_a_suggestion(tmp_path, capsys):
    marker = tmp_path / "ran"
    policy_file = tmp_path / "my_policy.py"
    policy_file.write_text(
        f"open({str(marker)!r}, 'w').close()\n"
        "class Cautious:\n    pass\n"
        "policy = Cautious()\n"
    )
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", "--policy", str(policy_file), "--out", str(tmp_path / "o")])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err
    assert error.startswith("usage: formation evaluate")  # the command's usage
    assert f"{policy_file}:Cautious" in error and f"{policy_file}:policy" in error
    assert not marker.exists()  # the file was read, never run


def test_run_says_when_it_leaves_the_shipped_agents_out(tmp_path):
    import subprocess
    import sys

    code = (
        "import sys\n"
        "sys.modules['torch'] = None\n"
        "from formation_env.cli import main\n"
        f"out = {str(tmp_path / 'r')!r}\n"
        "raise SystemExit(main(['run', '--policy', 'rhlf', '--out', out,"
        " '--animation', 'none', '--option', 'max_cycles=20']))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert "ppo, ppo-residual are left out of the comparison" in done.stdout
    assert 'pip install -e ".[rl]"' in done.stdout


def test_evaluate_says_when_the_seeds_make_no_difference(tmp_path, capsys):
    argv = ["evaluate", "--policy", "rhlf", "--scenarios", "paper", "random"]
    argv += ["--seeds", "2", "--out", str(tmp_path), "--option", "max_cycles=5"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "note: paper draws nothing from the seed" in out
    assert "note: random" not in out


def test_evaluate_a_shipped_agent_without_torch_names_the_extra(tmp_path):
    import subprocess
    import sys

    code = (
        "import sys\n"
        "sys.modules['torch'] = None\n"
        "from formation_env.cli import main\n"
        f"main(['evaluate', '--policy', 'ppo', '--out', {str(tmp_path)!r}])\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 2
    assert "needs torch (the rl extra)" in done.stderr
    assert 'pip install -e ".[rl]"' in done.stderr
    assert "Traceback" not in done.stderr


def test_a_settle_time_past_the_end_is_said(tmp_path, capsys):
    argv = ["evaluate", "--policy", "rhlf", "--out", str(tmp_path / "e")]
    assert main(argv + ["--option", "max_cycles=30"]) == 0
    out = capsys.readouterr().out
    assert "note: --settle-time 20 s is past the end of paper (3 s)" in out
    argv = [
        "run",
        "--policy",
        "rhlf",
        "--out",
        str(tmp_path / "r"),
        "--compare",
        "rhlf",
    ]
    argv += ["--animation", "none", "--option", "max_cycles=30", "--settle-time", "1"]
    assert main(argv) == 0
    assert "past the end" not in capsys.readouterr().out


def test_the_core_policy_module_names_where_the_resolver_went():
    import formation_env.policy as core

    with pytest.raises(
        AttributeError, match="from formation_env.evaluation import resolve_policy"
    ):
        core.resolve_policy  # noqa: B018
    with pytest.raises(AttributeError, match="has no attribute 'bogus'"):
        core.bogus  # noqa: B018
