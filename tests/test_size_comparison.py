"""``scripts/size_comparison.py``: its table, and a policy against itself."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def load_script():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location(
        "size_comparison", ROOT / "scripts" / "size_comparison.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_a_policy_against_itself_pays_exactly_the_best(tmp_path, capsys) -> None:
    script = load_script()
    out = tmp_path / "size.json"
    args = ["--seeds", "2", "--n-robots", "3", "--classical", "kanayama", "rhlf"]
    code = script.main([*args, "--learned", "self=kanayama", "--json", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    result = json.loads(out.read_text())
    columns = ["fig1", "straight n=3", "circle n=3"]
    for column in columns:
        assert result["J"]["self"][column] == result["J"]["kanayama"][column]
        assert result["rms"]["self"][column] == result["rms"]["kanayama"][column]
        assert result["best"][column] == ["kanayama", result["J"]["kanayama"][column]]
        assert result["ratio"]["self"][column] == 1.0
        assert result["meets"]["self"][column] is True
        seeds = 1 if column == "fig1" else 2
        assert result["below"]["self"][column] == seeds
        mine = result["J_per_seed"]["self"][column]
        assert mine == result["J_per_seed"]["kanayama"][column]
        assert len(mine) == seeds
        if seeds == 2:  # the start noise: two seeds, two episodes
            assert mine[0] != mine[1]
        assert result["J"]["rhlf"][column] > result["J"]["kanayama"][column]
    assert "seeds 1000000000 ... 1000000001" in text
    lines = text.splitlines()
    head = "| policy | `fig1` | `straight n=3` | `circle n=3` |"
    assert lines.count(head) == 2  # the J table and the RMS table
    rows = [line for line in lines if line.startswith("| self |")]
    assert len(rows) == 2
    assert rows[0].count("(1.000, yes; 1/1)") == 1
    assert rows[0].count("(1.000, yes; 2/2)") == 2
    best = next(line for line in lines if line.startswith("| best classical |"))
    assert best.count("(kanayama)") == 3
    assert "- self: yes" in lines


def test_bad_input_is_refused() -> None:
    script = load_script()
    with pytest.raises(SystemExit) as refused:
        script.main(["--seeds", "0"])
    assert refused.value.code == 2
    with pytest.raises(ValueError, match="both classical and learned"):
        script.measure({"a": "rhlf"}, {"a": "rhlf"}, script.cases(3, 1))
    with pytest.raises(ValueError, match="given twice"):
        script.labelled(["x=rhlf", "x=kanayama"])
