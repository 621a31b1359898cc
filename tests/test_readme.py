"""The README's Python snippets run as written (the training one on a tiny budget)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def test_the_readme_has_snippets():
    assert len(BLOCKS) >= 4


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_snippet_runs(index, tmp_path, monkeypatch):
    code = BLOCKS[index]
    if "class Cautious" in code:  # my_policy.py: a module, imported by the CLI
        (tmp_path / "my_policy.py").write_text(code)
        monkeypatch.syspath_prepend(str(tmp_path))
        import importlib

        module = importlib.import_module("my_policy")
        obs = [[0.1, 0.2, 0.1, 0.3, 0.0]]
        assert module.policy.act(obs).shape == (1, 2)
        return
    if "stable_baselines3" in code:
        code = code.replace(".learn(100_000)", ".learn(2_000)")
        code = code.replace(
            "VecNormalize(VecMonitor(venv)))",
            "VecNormalize(VecMonitor(venv)), n_steps=16, batch_size=64)",
        )
        assert "n_steps=16" in code and "learn(2_000)" in code
    monkeypatch.chdir(tmp_path)
    exec(compile(code, f"README block {index}", "exec"), {"__name__": "__readme__"})


def test_the_option_table_is_the_codes():
    from formation_env.config import options_table

    text = README.read_text()
    start = text.index("<!-- env-options:start -->\n") + len(
        "<!-- env-options:start -->\n"
    )
    end = text.index("\n<!-- env-options:end -->")
    assert text[start:end] == options_table()
