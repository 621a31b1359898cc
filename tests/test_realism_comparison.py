"""``scripts/realism_comparison.py`` on two short held-out episodes per condition."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from formation_env.evaluation import evaluate
from formation_env.evaluation.comparison import HELD_OUT_SEED_START, total_j
from formation_env.evaluation.policies import resolve_policy

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location(
        "realism_comparison", ROOT / "scripts" / "realism_comparison.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_the_table_compares_every_agent_on_the_same_episodes(tmp_path, capsys):
    script = _script()
    out = tmp_path / "table.md"
    argv = ["--seeds", "2", "--agents", "self=rhlf", "gain-schedule"]
    argv += ["--baselines", "rhlf", "kanayama", "--conditions", "a", "c"]
    argv += ["--option", "duration=3.0", "--out", str(out)]
    assert script.main(argv) == 0
    text = out.read_text()
    assert text.strip() == capsys.readouterr().out.strip()
    assert "**pose noise 0.02, delay 3** (2 seeds)" in text
    assert "**pose noise 0.02, delay 3, actuator noise 0.02** (2 seeds)" in text
    assert "delay 5" not in text
    assert "| learned | vs `rhlf` | vs `kanayama` |" in text
    assert f"seeds {HELD_OUT_SEED_START}..{HELD_OUT_SEED_START + 1}" in text
    # rhlf against itself: every ratio is exactly 1, none below 1
    assert text.count("| `self` | 1.000 (0/2) |") == 2
    cell = re.compile(r"\| `gain-schedule` \| (\d\.\d{3}) \((\d)/2\) \| (\d\.\d{3})")
    found = cell.findall(text)
    assert len(found) == 2
    # the ratio in the table is the one of separate runs on the same episodes
    seeds = [HELD_OUT_SEED_START, HELD_OUT_SEED_START + 1]
    options = {"pose_noise": 0.02, "delay": 3, "duration": 3.0}
    mine = total_j(
        evaluate(
            {"g": resolve_policy("gain-schedule")}, ["random"], seeds, options
        ).rows,
        "g",
    )
    base = total_j(
        evaluate({"r": resolve_policy("rhlf")}, ["random"], seeds, options).rows, "r"
    )
    ratio = np.array([mine[s] / base[s] for s in seeds])
    assert found[0][0] == f"{np.median(ratio):.3f}"
    assert int(found[0][1]) == int(np.sum(ratio < 1))
    assert float(found[0][0]) != 1.0  # a different policy: a real comparison


def test_ratios_are_per_seed_and_exactly_one_against_itself():
    script = _script()
    rows = [
        {"policy": p, "robot": "total", "seed": s, "J": j}
        for p, s, j in [("a", 1, 2.0), ("a", 2, 3.0), ("b", 1, 4.0), ("b", 2, 1.5)]
    ]
    assert script.ratios(rows, "a", "a").tolist() == [1.0, 1.0]
    assert script.ratios(rows, "a", "b").tolist() == [0.5, 2.0]
    with pytest.raises(ValueError, match="share no episode"):
        script.ratios(rows, "a", "c")


@pytest.mark.parametrize(
    "argv",
    [
        ["--seeds", "0"],
        ["--actuator", "0"],
        ["--agents", "rhlf", "--baselines", "rhlf"],
        ["--agents", "x=rhlf", "x=kanayama"],
        ["--conditions", "d"],
    ],
)
def test_bad_arguments_are_refused(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        _script().main(argv)
    assert exit_info.value.code == 2
    assert "error:" in capsys.readouterr().err
