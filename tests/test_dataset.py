"""``formation dataset``: a Minari round trip of Follower-v0's episodes.

Written with the CLI, loaded with ``minari.load_dataset``, checked with the
checks of Minari's own test suite (``check_env_recovery`` and
``check_data_integrity`` of ``tests/common.py`` in Farama-Foundation/Minari,
restated here: they are not part of the installed package), and replayed in
``dataset.recover_environment()`` from every episode's seed to the same
rewards.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

from formation_env.baselines import RHLFPolicy
from formation_env.cli import main

minari = pytest.importorskip("minari")
pytest.importorskip("h5py")
pytest.importorskip("PIL")  # minari 0.5.4 HDF5 storage imports it

SCENARIO = "random"
OPTIONS = {"max_cycles": 40}
SEEDS = [3, 4, 5]
DATASET_ID = "formation_env/random/rhlf-v0"


@pytest.fixture
def datasets(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def _write(*extra: str, policy: str = "rhlf", seeds: int = 3) -> int:
    return main(
        [
            "dataset",
            "--policy",
            policy,
            "--scenario",
            SCENARIO,
            "--seeds",
            str(seeds),
            "--seed-start",
            str(SEEDS[0]),
            "--option",
            f"max_cycles={OPTIONS['max_cycles']}",
            *extra,
        ]
    )


def _episode_seeds(dataset) -> list[int]:
    metadata = dataset.storage.get_episode_metadata(dataset.episode_indices)
    return [int(m["seed"]) for m in metadata]


# Minari's tests/common.py: check_env_recovery and check_data_integrity


def check_env_recovery(env: gymnasium.Env, dataset) -> None:
    recovered = dataset.recover_environment()
    assert recovered.spec == env.spec
    assert data_equivalence(recovered.observation_space, env.observation_space)
    assert data_equivalence(dataset.spec.observation_space, env.observation_space)
    assert data_equivalence(recovered.action_space, env.action_space)
    assert data_equivalence(dataset.spec.action_space, env.action_space)


def check_data_integrity(dataset, episode_indices: list[int]) -> None:
    episodes = list(dataset.iterate_episodes(episode_indices))
    assert dataset.total_episodes == len(episodes)
    total_steps = 0
    for episode in episodes:
        total_steps += len(episode)
        assert len(episode.observations) == len(episode) + 1
        assert len(episode.actions) == len(episode)
        for obs in episode.observations:
            assert dataset.observation_space.contains(obs)
        for action in episode.actions:
            assert dataset.action_space.contains(action)
        assert len(episode) == len(episode.rewards)
        assert len(episode) == len(episode.terminations)
        assert len(episode) == len(episode.truncations)
    assert total_steps == dataset.total_steps


def test_round_trip(datasets: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _write() == 0
    assert DATASET_ID in capsys.readouterr().out
    assert (datasets / DATASET_ID / "data" / "metadata.json").is_file()

    dataset = minari.load_dataset(DATASET_ID)
    assert DATASET_ID in minari.list_local_datasets()
    env = gymnasium.make("formation_env/Follower-v0", scenario=SCENARIO, **OPTIONS)
    check_env_recovery(env, dataset)
    check_data_integrity(dataset, list(dataset.episode_indices))
    assert dataset.total_episodes == len(SEEDS)
    assert _episode_seeds(dataset) == SEEDS
    made = dataset.storage.metadata["formation_env"]
    assert made["seeds"] == SEEDS and made["policy"] == "rhlf"
    assert made["learner"] == "robot_2"

    replay = dataset.recover_environment()
    costs = []
    for episode, seed in zip(dataset.iterate_episodes(), SEEDS, strict=True):
        observation, _ = replay.reset(seed=seed)
        assert np.array_equal(observation, episode.observations[0])
        rewards, ends = [], []
        for t, action in enumerate(episode.actions):
            observation, reward, terminated, truncated, _ = replay.step(action)
            assert np.array_equal(observation, episode.observations[t + 1])
            rewards.append(reward)
            ends.append((terminated, truncated))
        assert np.array_equal(rewards, episode.rewards)  # bit for bit, one machine
        assert [t for t, _ in ends] == episode.terminations.tolist()
        assert [t for _, t in ends] == episode.truncations.tolist()
        assert episode.truncations[-1] and not episode.terminations.any()
        costs.append(-float(np.sum(episode.rewards)))
    # different seeds, different formations: the episodes differ
    assert len(set(costs)) == len(SEEDS)


def test_the_records_are_the_policy_and_the_cost(datasets: Path) -> None:
    """Actions are RH-LF's on the recorded observations; rewards -L(e) dt (13)."""
    assert _write() == 0
    dataset = minari.load_dataset(DATASET_ID)
    law = RHLFPolicy()
    q1, q2, q3, dt = 0.1, 0.1, 0.05, 0.1  # the paper's weights (section 4) and dt
    for episode in dataset.iterate_episodes():
        expected = law.act(episode.observations[:-1].astype(np.float64))
        np.testing.assert_allclose(episode.actions, expected, rtol=1e-6, atol=1e-6)
        e = episode.observations[1:].astype(np.float64)
        cost = (q1 * e[:, 0] ** 2 + q2 * e[:, 1] ** 2 + q3 * e[:, 2] ** 2) * dt
        np.testing.assert_allclose(-episode.rewards, cost, rtol=1e-5, atol=1e-9)


def test_an_existing_id_is_refused_and_overwritten_only_when_ours(
    datasets: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _write(seeds=1) == 0
    data = datasets / DATASET_ID / "data" / "metadata.json"
    before = data.read_bytes()
    with pytest.raises(SystemExit) as refused:
        _write(seeds=2)
    assert refused.value.code == 2
    assert "--overwrite" in capsys.readouterr().err
    assert data.read_bytes() == before
    assert _write("--overwrite", seeds=2) == 0
    assert minari.load_dataset(DATASET_ID).total_episodes == 2

    # a file added to our dataset since: not replaced with it
    notes = datasets / DATASET_ID / "data" / "notes.txt"
    notes.write_text("mine")
    with pytest.raises(SystemExit):
        _write("--overwrite", seeds=1)
    assert "did not write (data/notes.txt)" in capsys.readouterr().err
    assert notes.read_text() == "mine"
    assert minari.load_dataset(DATASET_ID).total_episodes == 2
    notes.unlink()

    # a dataset this command did not write is never replaced
    foreign = datasets / "theirs" / "expert-v0"
    (foreign / "data").mkdir(parents=True)
    (foreign / "data" / "metadata.json").write_text("{}")
    with pytest.raises(SystemExit):
        _write("--id", "theirs/expert-v0", "--overwrite", seeds=1)
    assert "not written by formation dataset" in capsys.readouterr().err
    assert (foreign / "data" / "metadata.json").read_text() == "{}"
    assert sorted(p.name for p in foreign.iterdir()) == ["data"]


@pytest.mark.parametrize(
    "words, message",
    [
        (["--id", "formation_env/random/rhlf"], "has no version"),
        (["--id", "../escape-v0"], "not a Minari dataset id"),
        (["--option", "normalize_actions=True"], "physical units"),
        (["--learner", "robot_9"], "learner must be one of"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(
    datasets: Path, capsys: pytest.CaptureFixture[str], words, message
) -> None:
    with pytest.raises(SystemExit) as refused:
        _write(*words, seeds=1)
    assert refused.value.code == 2
    assert message in capsys.readouterr().err
    assert not (datasets / "formation_env").exists()


def test_the_optimum_inputs(datasets: Path) -> None:
    """The optimum's inputs of robot_2 (led by R1 alone) cost at most RH-LF's."""
    pytest.importorskip("casadi")
    from formation_env.evaluation.optimum import episode_optimum

    options = {"max_cycles": 80}
    ids = {}
    for policy in ("optimum", "rhlf", "rhlf-rh", "kanayama"):
        ids[policy] = f"formation_env/paper/{policy}-v0"
        code = main(
            ["dataset", "--policy", policy, "--scenario", "paper", "--seeds", "1"]
            + ["--option", "max_cycles=80", "--id", ids[policy]]
        )
        assert code == 0
    cost = {
        p: -float(np.sum(next(minari.load_dataset(i).iterate_episodes()).rewards))
        for p, i in ids.items()
    }
    optimum = episode_optimum("paper", 0, options, smoothing=())
    # float32 actions: the optimum's J to about 1e-6 relative
    assert cost["optimum"] == pytest.approx(optimum.J["robot_2"], rel=1e-5)
    # robot_2 is led by R1 alone: its optimum bounds every policy's J
    assert all(cost["optimum"] < cost[p] for p in ("rhlf", "rhlf-rh", "kanayama"))
    with pytest.raises(SystemExit):
        main(
            ["dataset", "--policy", "optimum", "--scenario", "paper", "--seeds", "1"]
            + ["--option", "max_cycles=20", "--learner", "robot_3"]
        )


def test_the_env_imports_without_minari(tmp_path: Path) -> None:
    """No minari: the package imports, the command says which extra to install."""
    code = (
        "import sys; sys.modules['minari'] = None\n"
        "import formation_env, formation_env.evaluation.dataset\n"
        "from formation_env.cli import main\n"
        "try:\n"
        "    main(['dataset', '--policy', 'rhlf', '--seeds', '1'])\n"
        "except SystemExit as e:\n"
        "    print('exit', e.code)\n"
    )
    env = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path)}
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env
    )
    assert "exit 2" in done.stdout, done.stderr
    assert "the dataset extra" in done.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow  # about 15 s alone, half of it importing torch
def test_the_behaviour_cloning_example(
    datasets: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """examples/behaviour_cloning.py on a tiny budget: dataset, clone, evaluate."""
    pytest.importorskip("torch")
    pytest.importorskip("onnxruntime")
    import importlib.util

    from formation_env.evaluation import resolve_policy

    example = Path(__file__).resolve().parents[1] / "examples" / "behaviour_cloning.py"
    spec = importlib.util.spec_from_file_location("behaviour_cloning", example)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.chdir(tmp_path)
    words = ["--episodes", "2", "--epochs", "2", "--eval-seeds", "1"]
    result = module.main([*words, "--max-cycles", "30", "--out", "bc"])
    assert result["episodes"] == 2 and result["steps"] == 60
    assert set(result["J"]) == {"paper", "random"}
    for scores in result["J"].values():
        assert all(np.isfinite(v) and v > 0 for v in scores.values())
    assert (datasets / result["dataset"] / "data").is_dir()
    clone = resolve_policy(str(tmp_path / "bc" / "policy.onnx"))
    assert clone.act(np.zeros((3, 5))).shape == (3, 2)


def test_the_docs_round_trip(datasets: Path, capsys: pytest.CaptureFixture[str]):
    """docs/datasets.md's python block, on a small dataset of the id it loads."""
    from snippets import ROOT, python_blocks

    (block,) = [b for b in python_blocks(ROOT / "docs" / "datasets.md") if b.runner]
    assert block.runner == "tests/test_dataset.py"
    words = ["dataset", "--policy", "rhlf-rh", "--scenario", "random", "--seeds", "2"]
    words += ["--option", "max_cycles=30", "--id", "formation_env/random/rhlf-rh-v0"]
    assert main(words) == 0
    exec(compile(block.code, block.label, "exec"), {"__name__": "__snippet__"})
    assert "2 episodes, 60 steps" in capsys.readouterr().out
