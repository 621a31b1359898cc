"""scripts/benchmark.py measures its peers or says it did not: never a stored figure.

No real measuring here: ``timed_loop`` is replaced by a constant rate, so these
tests take well under a second and need neither mpe2 nor vmas (the parts that
load the real peers are skipped when they are absent). The script runs the
sections of ``scripts/bench/``, a module per measured thing.
"""

from __future__ import annotations

import importlib
import re
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"
SCRIPT = SCRIPTS / "benchmark.py"
PARTS = sorted((SCRIPTS / "bench").glob("*.py"))
TARGET_SINGLE = "FormationEnv 'paper' >= 20x MPE2 simple_spread steps/s"


def _benchmark_modules() -> list[str]:
    return [n for n in sys.modules if n in ("benchmark", "bench") or n[:6] == "bench."]


@pytest.fixture()
def bench(monkeypatch):
    """The script and its parts, imported afresh, with no real measuring."""
    monkeypatch.syspath_prepend(str(SCRIPTS))
    for name in _benchmark_modules():
        monkeypatch.delitem(sys.modules, name)
    script = importlib.import_module("benchmark")
    measuring = importlib.import_module("bench.measuring")
    peers = importlib.import_module("bench.peers")
    targets = importlib.import_module("bench.targets")
    # No real measuring: every loop is built, none is run.
    monkeypatch.setattr(measuring, "timed_loop", lambda step, seconds, min_iters=3: 1e3)
    yield SimpleNamespace(
        main=script.main,
        NotMeasured=measuring.NotMeasured,
        Figure=measuring.Figure,
        paired_ratio=measuring.paired_ratio,
        load_mpe2=peers.load_mpe2,
        load_vmas=peers.load_vmas,
        Target=targets.Target,
    )
    for name in _benchmark_modules():  # this test's imports go with it
        sys.modules.pop(name, None)


def block(monkeypatch, *names):
    """Make ``names`` unimportable (``import`` raises ImportError)."""
    for name in list(sys.modules):
        if name.split(".")[0] in names:
            monkeypatch.delitem(sys.modules, name)
    for name in names:
        monkeypatch.setitem(sys.modules, name, None)


def target_row(out: str, label: str) -> str:
    rows = [row for row in out.splitlines() if row.strip().startswith(label)]
    assert len(rows) == 1, out
    return rows[0]


@pytest.mark.parametrize("path", [SCRIPT, *PARTS], ids=lambda p: p.name)
def test_no_stored_peer_figure_in_the_script(path):
    source = path.read_text()
    assert "REFERENCE" not in source
    assert "the issue's figure" not in source
    # No number bound to a name about a peer (a stand-in for a measurement).
    assert not re.search(r"^(MPE2|VMAS|MPE|PEER)\w*\s*=\s*[\d_.]+", source, re.M)


def test_every_section_is_a_module_of_its_own(bench):
    script = sys.modules["benchmark"]
    names = [module.__name__ for module in (*script.TIMED, *script.UNTIMED)]
    assert names == [
        f"bench.{name}"
        for name in (
            "single",
            "batched",
            "follower_vector",
            "render",
            "rhlf",
            "ppo",
            "memory",
            "soak",
        )
    ]
    assert script.SECTIONS == (
        "single",
        "batched",
        "gymnasium",
        "render",
        "rhlf",
        "ppo",
        "memory",
        "soak",
    )
    assert len(SCRIPT.read_text().splitlines()) < 300


def test_loader_reports_mpe2_missing(bench, monkeypatch):
    block(monkeypatch, "mpe2")
    with pytest.raises(bench.NotMeasured, match="mpe2 does not import"):
        bench.load_mpe2()


def test_loader_reports_vmas_missing(bench, monkeypatch):
    block(monkeypatch, "vmas")
    with pytest.raises(bench.NotMeasured, match="vmas does not import"):
        bench.load_vmas()


def test_missing_mpe2_is_not_measured_and_exits_non_zero(bench, monkeypatch, capsys):
    block(monkeypatch, "mpe2")
    status = bench.main(["--sections", "single", "--repeats", "2", "--seconds", "0"])
    out = capsys.readouterr().out
    assert status != 0
    assert re.search(r"MPE2: not measured: mpe2 does not import", out), out
    assert re.search(r"MPE2 simple_spread \(N=3, continuous\)\s+not measured", out)
    row = target_row(out, TARGET_SINGLE)
    assert "NOT MEASURED" in row and " met" not in row
    # Nothing after the label is a figure: no number stands in for MPE2's.
    after = row.split("(measured in the same run)", 1)[1]
    assert not re.search(r"\d", after.split("(", 1)[0]), row
    assert "ours/theirs" not in out
    assert "3,800" not in out and "3800" not in out
    assert "exit status 1" in out


def test_missing_vmas_is_not_measured_and_exits_non_zero(bench, monkeypatch, capsys):
    block(monkeypatch, "mpe2", "vmas")
    status = bench.main(
        ["--sections", "single,batched", "--repeats", "1", "--seconds", "0"]
    )
    out = capsys.readouterr().out
    assert status != 0
    assert "VMAS: not measured: vmas does not import" in out
    vmas_rows = [row for row in out.splitlines() if "VMAS num_envs" in row]
    assert len(vmas_rows) == 4
    assert all("not measured" in row and "ours/theirs" not in row for row in vmas_rows)
    assert "NOT MEASURED" in target_row(out, TARGET_SINGLE)


def test_no_peers_option_is_not_measured_either(bench, capsys):
    status = bench.main(["--sections", "single", "--no-peers", "--seconds", "0"])
    out = capsys.readouterr().out
    assert status != 0
    assert "MPE2: not measured: skipped (--no-peers)" in out
    assert "NOT MEASURED" in target_row(out, TARGET_SINGLE)


@pytest.fixture()
def no_fake_left():
    """The fake mpe2's modules leave ``sys.modules`` with the test."""
    before = {name for name in sys.modules if name.split(".")[0] == "mpe2"}
    yield
    for name in [n for n in sys.modules if n.split(".")[0] == "mpe2"]:
        if name not in before:
            del sys.modules[name]


def fake_mpe2(tmp_path, monkeypatch, modules):
    package = tmp_path / "mpe2"
    package.mkdir()
    (package / "__init__.py").write_text("__version__ = '9.9.9'\n")
    for name, text in modules.items():
        (package / f"{name}.py").write_text(text)
    block(monkeypatch, "mpe2")
    monkeypatch.delitem(sys.modules, "mpe2")
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()


def test_loader_takes_the_newest_simple_spread(
    bench, tmp_path, monkeypatch, no_fake_left
):
    ok = "def parallel_env(**kwargs):\n    raise RuntimeError('fake')\n"
    fake_mpe2(
        tmp_path,
        monkeypatch,
        {
            "simple_spread_v3": ok,
            "simple_spread_v12": ok,
            "simple_spread_v4": ok,
            "simple_tag_v9": ok,
        },
    )
    module, what = bench.load_mpe2()
    assert module.__name__ == "mpe2.simple_spread_v12"
    assert "simple_spread_v12" in what and "the newest" in what


def test_loader_falls_back_and_says_why(bench, tmp_path, monkeypatch, no_fake_left):
    ok = "def parallel_env(**kwargs):\n    raise RuntimeError('fake')\n"
    fake_mpe2(
        tmp_path,
        monkeypatch,
        {"simple_spread_v3": ok, "simple_spread_v5": "raise ImportError('broken')\n"},
    )
    module, what = bench.load_mpe2()
    assert module.__name__ == "mpe2.simple_spread_v3"
    assert "simple_spread_v5: ImportError: broken" in what


def test_loader_without_any_simple_spread(bench, tmp_path, monkeypatch, no_fake_left):
    fake_mpe2(tmp_path, monkeypatch, {"simple_tag_v9": "x = 1\n"})
    with pytest.raises(bench.NotMeasured, match="has no simple_spread_vN"):
        bench.load_mpe2()


def test_a_peer_that_fails_to_build_is_not_measured(
    bench, tmp_path, monkeypatch, capsys, no_fake_left
):
    fake = "def parallel_env(**kwargs):\n    raise RuntimeError('no world')\n"
    fake_mpe2(tmp_path, monkeypatch, {"simple_spread_v7": fake})
    status = bench.main(["--sections", "single", "--repeats", "1", "--seconds", "0"])
    out = capsys.readouterr().out
    assert status != 0
    assert re.search(
        r"MPE2 simple_spread_v7 .*not measured: RuntimeError: no world", out
    )
    assert "NOT MEASURED" in target_row(out, TARGET_SINGLE)


def test_targets_are_judged_on_the_median(bench):
    figure = bench.Figure([1.0, 20.0, 16.0])
    assert figure.median == 16.0 and figure.low == 1.0 and figure.high == 20.0
    text, measured = bench.Target("t", figure, 15.0, suffix="x", fmt=".1f").row(4)
    assert measured and text.rstrip().endswith(" met") and "[1.0x - 20.0x" in text
    ratio = bench.paired_ratio(bench.Figure([30.0, 40.0]), bench.Figure([2.0, 4.0]))
    assert ratio.values == [15.0, 10.0]
    missing = bench.paired_ratio(bench.Figure([1.0]), bench.NotMeasured("gone"))
    assert isinstance(missing, bench.NotMeasured) and "gone" in str(missing)


def test_the_installed_mpe2_is_found(bench):
    pytest.importorskip("mpe2")
    module, what = bench.load_mpe2()
    assert re.fullmatch(r"mpe2\.simple_spread_v\d+", module.__name__)
    assert hasattr(module, "parallel_env") and "mpe2 " in what


def test_the_installed_vmas_is_found(bench):
    pytest.importorskip("vmas")
    _, _, what = bench.load_vmas()
    assert what.startswith("vmas ")
