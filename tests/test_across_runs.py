"""Statistics over training runs (``formation compare --runs``, rliable).

The IQM and the median are checked against sums written out here, the
performance profile against counting, and the command end to end on two
perturbed copies of the shipped gain-schedule agent (numpy only, no
training): its table against the scores recomputed from the rows it wrote.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

pytest.importorskip("rliable")
safetensors_numpy = pytest.importorskip("safetensors.numpy")

from formation_env.agents.policy import MODELS_DIR  # noqa: E402
from formation_env.cli import main  # noqa: E402
from formation_env.evaluation import across_runs  # noqa: E402
from formation_env.evaluation.comparison import (  # noqa: E402
    HELD_OUT_SEED_START,
    PROFILE_FILE,
)


def test_iqm_and_median_are_the_sums_written_out():
    rng = np.random.default_rng(3)
    scores = rng.lognormal(0.5, 0.4, size=(3, 8))  # 24 scores: middle half = 12
    stats = across_runs.aggregate({"k": scores}, reps=500)["k"]
    middle = np.sort(scores.ravel())[6:18]
    assert stats.iqm == pytest.approx(middle.mean(), rel=1e-12)
    per_episode = scores.mean(axis=0)
    assert stats.median == pytest.approx(np.median(per_episode), rel=1e-12)
    assert stats.runs == 3 and stats.episodes == 8
    assert stats.iqm_ci[0] <= stats.iqm <= stats.iqm_ci[1]
    assert stats.median_ci[0] <= stats.median <= stats.median_ci[1]
    assert stats.iqm_ci[0] < stats.iqm_ci[1]  # the runs differ: a real interval


def test_the_bootstrap_is_seeded_and_leaves_numpys_generator_alone():
    scores = {"k": np.random.default_rng(1).uniform(1, 3, size=(3, 5))}
    np.random.seed(123)
    expected_next = np.random.random()
    np.random.seed(123)
    first = across_runs.aggregate(scores, reps=300)
    assert np.random.random() == expected_next
    assert across_runs.aggregate(scores, reps=300) == first
    assert across_runs.aggregate(scores, reps=300, seed=1) != first


def test_identical_runs_have_an_interval_of_zero_width():
    row = np.array([1.0, 2.0, 3.0, 4.0])
    stats = across_runs.aggregate({"k": np.stack([row, row])}, reps=200)["k"]
    assert stats.iqm_ci == (stats.iqm, stats.iqm) == (2.5, 2.5)


def test_performance_profile_counts_the_scores_above_tau():
    scores = {"k": np.array([[0.5, 1.5, 2.5], [1.0, 2.0, 3.0]])}
    taus = np.array([0.0, 1.0, 2.0, 3.0])
    profiles, bands = across_runs.performance_profiles(scores, taus, reps=200)
    flat = scores["k"].ravel()
    np.testing.assert_allclose(profiles["k"], [(flat > t).mean() for t in taus])
    assert bands["k"].shape == (2, 4)
    assert np.all(bands["k"][0] <= profiles["k"] + 1e-12)
    assert np.all(profiles["k"] <= bands["k"][1] + 1e-12)


def test_score_matrix_is_the_reference_over_the_run():
    runs = [{1: 2.0, 2: 4.0}, {1: 1.0, 2: 8.0, 3: 5.0}]
    scores = across_runs.score_matrix(runs, {1: 4.0, 2: 4.0, 3: 1.0})
    np.testing.assert_array_equal(scores, [[2.0, 1.0], [4.0, 0.5]])
    with pytest.raises(ValueError, match="finite and > 0"):
        across_runs.score_matrix([{1: 0.0}], {1: 1.0})
    with pytest.raises(ValueError, match="share no held-out episode"):
        across_runs.score_matrix([{1: 1.0}], {2: 1.0})


def test_runs_are_grouped_by_kind_or_label():
    kinds = {"a": "ppo", "b": "ppo", "c": "gain-schedule", "d": "gain-schedule"}
    groups = across_runs.group_runs(["a", "c", "b", "d"], kinds.__getitem__)
    assert groups == {"ppo": ["a", "b"], "gain-schedule": ["c", "d"]}
    labelled = across_runs.group_runs(["x=a", "x=c"], kinds.__getitem__)
    assert labelled == {"x": ["a", "c"]}
    with pytest.raises(ValueError, match="at least 2 runs per kind, got 1 for ppo: a"):
        across_runs.group_runs(["a", "c", "d"], kinds.__getitem__)
    with pytest.raises(ValueError, match="a is given twice"):
        across_runs.group_runs(["a", "a"], kinds.__getitem__)


def perturbed_gain_schedule(directory, seed):
    """A copy of the shipped gain-schedule agent, its weights moved a little."""
    shutil.copytree(MODELS_DIR / "gain-schedule", directory)
    weights_file = directory / "policy.safetensors"
    with open(weights_file, "rb") as handle:
        raw = handle.read()
    header = json.loads(raw[8 : 8 + int.from_bytes(raw[:8], "little")])
    tensors = safetensors_numpy.load(raw)
    rng = np.random.default_rng(seed)
    moved = {k: v + rng.normal(0, 0.05, v.shape) for k, v in tensors.items()}
    safetensors_numpy.save_file(moved, weights_file, metadata=header["__metadata__"])
    return directory


def test_compare_runs_reports_the_statistics_of_its_rows(tmp_path, monkeypatch):
    monkeypatch.setattr(across_runs, "INTERVAL_REPS", 300)  # the shipped 50,000: 10 s
    monkeypatch.setattr(across_runs, "PROFILE_REPS", 100)
    runs = [perturbed_gain_schedule(tmp_path / f"gs-{s}", s) for s in (1, 2)]
    out = tmp_path / "cmp"
    readme = tmp_path / "docs" / "page.md"
    readme.parent.mkdir()
    readme.write_text("intro\n<!-- runs:start -->\nold\n<!-- runs:end -->\n")
    argv = ["compare", "--policy", "rhlf", "--seeds", "4", "--out", str(out)]
    argv += ["--runs", *map(str, runs), "--readme", str(readme)]
    argv += ["--readme-block", "runs", "--no-progress"]
    assert main(argv) == 0
    assert (out / PROFILE_FILE).is_file()
    rows = json.loads((out / "runs_random_metrics.json").read_text())
    reference = json.loads((out / "random_metrics.json").read_text())

    def totals(rows, policy):
        return {
            r["seed"]: r["J"]
            for r in rows
            if r["policy"] == policy and r["robot"] == "total"
        }

    j_rhlf = totals(reference, "rhlf")
    assert sorted(j_rhlf) == [HELD_OUT_SEED_START + k for k in range(4)]
    scores = np.array(
        [[j_rhlf[s] / totals(rows, str(r))[s] for s in j_rhlf] for r in runs]
    )
    iqm = np.sort(scores.ravel())[2:6].mean()
    table = (out / "comparison.md").read_text()
    line = next(x for x in table.splitlines() if x.startswith("| gain-schedule | 2 |"))
    assert line.split("|")[3].strip().startswith(f"{iqm:.3f} [")
    assert "](performance_profile.png)" in table
    page = readme.read_text()
    assert "](../cmp/performance_profile.png)" in page and "old" not in page


def test_compare_refuses_a_kind_with_one_run(tmp_path, capsys):
    run = perturbed_gain_schedule(tmp_path / "gs", 1)
    argv = ["compare", "--policy", "rhlf", "--runs", str(run), "ppo"]
    argv += ["--out", str(tmp_path / "cmp")]
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "at least 2 runs per kind, got 1 for gain-schedule" in err
    assert not (tmp_path / "cmp").exists()
