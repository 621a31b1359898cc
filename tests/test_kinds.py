"""Every kind of trained agent in ``agents.kinds.KINDS``, end to end, tiny.

Each kind trains through ``formation train --kind`` on a tiny recipe, loads
by path and by its shipped name, evaluates by the command ``formation
train`` prints, and exports where the table says it does (else the export
is refused in one line). What a kind needs, missing, is one line naming the
extra, for loading and for training, before anything runs or is written.
"""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("safetensors")

from tiny_recipes import TINY  # noqa: E402

from formation_env.agents import load_policy  # noqa: E402
from formation_env.agents.kinds import KINDS, get_kind, kind_of  # noqa: E402
from formation_env.agents.policy import MODELS_DIR  # noqa: E402
from formation_env.agents.recipe import CONFIG_DIR  # noqa: E402
from formation_env.cli import main  # noqa: E402
from formation_env.evaluation import (  # noqa: E402
    BUILTIN_POLICIES,
    POLICY_SPEC_HELP,
    SHIPPED_AGENTS,
    resolve_policy,
)

OBS = np.random.default_rng(0).uniform(-0.5, 0.5, size=(3, 5))


def test_every_kind_has_a_tiny_recipe_here():
    assert set(TINY) == set(KINDS)


@pytest.fixture(scope="module", params=list(KINDS))
def trained(request, tmp_path_factory):
    """``(kind, out, printed line)`` of a tiny ``formation train --kind``."""
    name = request.param
    root = tmp_path_factory.mktemp(name)
    recipe, timesteps = TINY[name]
    (root / "tiny.yaml").write_text(recipe)
    out = root / "agent"
    argv = ["train", "--kind", name, "--timesteps", str(timesteps), "--seed", "1"]
    argv += ["--config", str(root / "tiny.yaml"), "--out", str(out), "--no-progress"]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(argv) == 0
    return name, out, printed.getvalue()


def test_a_kind_trains_into_an_agent_of_that_kind(trained):
    name, out, _ = trained
    assert kind_of(out) is get_kind(name)
    assert (out / "policy.json").is_file() and (out / "train.json").is_file()


def test_a_kind_loads_by_path_and_by_name(trained):
    name, out, _ = trained
    by_path = load_policy(out)
    assert np.asarray(by_path.act(OBS)).shape == (3, 2)
    assert np.asarray(resolve_policy(str(out)).act(OBS)).shape == (3, 2)
    # the shipped agent of the kind: agents/models/NAME, --policy NAME
    assert kind_of(MODELS_DIR / name) is get_kind(name)
    shipped = resolve_policy(name)
    np.testing.assert_array_equal(shipped.act(OBS), load_policy(name).act(OBS))
    assert type(shipped) is type(by_path)


def test_a_kind_evaluates_by_the_command_train_prints(trained, tmp_path, capsys):
    _, out, printed = trained
    command = printed.split("evaluate with: formation ")[1].rstrip(")\n").split()
    assert command == ["evaluate", "--policy", str(out)]
    argv = [*command, "--scenarios", "straight", "--option", "max_cycles=5"]
    assert main([*argv, "--out", str(tmp_path / "e"), "--no-progress"]) == 0
    assert f"{out}  straight  total" in capsys.readouterr().out


def test_a_kind_exports_where_the_table_says(trained, tmp_path, capsys):
    name, out, _ = trained
    onnx = tmp_path / "agent.onnx"
    if KINDS[name].export is None:
        with pytest.raises(SystemExit) as exit_info:
            main(["export", str(out), "--onnx", str(onnx)])
        assert exit_info.value.code == 2
        error = capsys.readouterr().err.strip().splitlines()[-1]
        assert f"a {name} agent does not export to ONNX" in error
        assert not onnx.exists()
        return
    pytest.importorskip("onnxruntime")
    assert main(["export", str(out), "--onnx", str(onnx)]) == 0
    np.testing.assert_allclose(
        load_policy(onnx).act(OBS), load_policy(out).act(OBS), atol=1e-5
    )


def test_the_policy_help_names_the_baselines_and_the_shipped_agents_apart():
    assert set(BUILTIN_POLICIES) == {"rhlf", "rhlf-rh", "kanayama", "nmpc"}
    assert set(SHIPPED_AGENTS) == set(KINDS)
    baselines, agents = POLICY_SPEC_HELP.split("; a shipped agent: ")
    assert all(name not in baselines for name in KINDS if name != "ppo")
    assert agents.startswith(", ".join(KINDS) + ";")
    help_text = subprocess.run(
        [sys.executable, "-m", "formation_env.cli", "--help"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "Shipped agents -- ppo:" in " ".join(help_text.split())


def test_every_kind_ships_an_agent_of_its_kind_and_has_its_recipe():
    assert {p.name for p in MODELS_DIR.iterdir() if p.is_dir()} == set(KINDS)
    for name, kind in KINDS.items():
        assert kind_of(MODELS_DIR / name).name == name
        if kind.recipe is not None:
            assert (CONFIG_DIR / kind.recipe).is_file(), kind.recipe


def _without(module: str, argv: list[str]) -> subprocess.CompletedProcess[str]:
    code = (
        "import sys\n"
        f"sys.modules[{module!r}] = None\n"
        "from formation_env.cli import main\n"
        f"raise SystemExit(main({argv!r}))\n"
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def test_a_gain_schedule_agent_without_safetensors_names_the_extra(tmp_path):
    done = _without(
        "safetensors", ["evaluate", "--policy", "gain-schedule", "--out", str(tmp_path)]
    )
    assert done.returncode == 2, done.stderr
    assert "needs safetensors (the rl extra)" in done.stderr
    assert 'pip install -e ".[rl]"' in done.stderr
    assert "Traceback" not in done.stderr


def test_training_a_kind_without_torch_names_the_extra_first(tmp_path):
    out = tmp_path / "run"
    argv = ["train", "--kind", "gain-schedule", "--timesteps", "10", "--out", str(out)]
    done = _without("torch", argv)
    assert done.returncode == 2, done.stderr
    assert "training a gain-schedule agent needs torch (the rl extra)" in done.stderr
    assert "Traceback" not in done.stderr
    assert not out.exists()  # refused before the run took its folder
