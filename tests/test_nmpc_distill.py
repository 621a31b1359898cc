"""The distilled NMPC follower (``nmpc-distill``): its recipe end to end, tiny.

``formation train --kind nmpc-distill`` on a tiny budget: behaviour cloning
of ``nmpc``, DAgger with ``nmpc`` in the student's shadow, ES on ``J``; the
agent it writes is the validated snapshot with the least ratio, loads with
numpy and safetensors, acts ``(v_r, omega_r)`` exactly at zero error, sees
the twist ``nmpc`` measures, and its run is reproducible from its seed.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("safetensors")
pytest.importorskip("casadi")

from formation_env.agents.nmpc_distill import (  # noqa: E402
    FEATURE_SCALE,
    HEAD_FILE,
    KIND,
    WEIGHTS_FILE,
    NMPCDistillPolicy,
    TwistHistory,
    load_nmpc_distill,
    save_nmpc_distill,
    shapes,
)
from formation_env.agents.nmpc_distill_training import (  # noqa: E402
    NMPCDistillConfig,
    SizedEpisodes,
    initial_vector,
    rollout,
)
from formation_env.baselines import NMPCPolicy  # noqa: E402
from formation_env.baselines.nmpc import measured_twist  # noqa: E402
from formation_env.batch import BatchedFormationEnv  # noqa: E402

TINY = """\
hidden: [8]
scenario_options: [{}, {initial_noise: [1.0, 1.2]}]
bc_episodes: 2
dagger_rounds: 1
dagger_episodes: 2
bc_epochs: 2
bc_batch: 256
es_population: 2
es_episodes: 2
generations: 2
eval_every: 1
validation_seeds: 1
"""


def _train(
    tmp_path: Path, name: str, *extra: str, timesteps: int = 100000, recipe: str = TINY
) -> subprocess.CompletedProcess[str]:
    config = tmp_path / f"{name}.yaml"
    config.write_text(recipe)
    return subprocess.run(
        [sys.executable, "-m", "formation_env.cli", "train", "--kind", KIND]
        + ["--timesteps", str(timesteps), "--seed", "3", "--config", str(config)]
        + ["--out", str(tmp_path / name), "--no-progress", *extra],
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp_path = tmp_path_factory.mktemp("nmpc_distill")
    for name in ("a", "b"):
        done = _train(tmp_path, name)
        assert done.returncode == 0, done.stderr
    return tmp_path


def test_the_recipe_writes_the_best_validated_agent(run: Path) -> None:
    out = run / "a"
    record = json.loads((out / "train.json").read_text())
    assert "formation train --kind nmpc-distill" in record["command"]
    curve = record["validation"]["curve"]
    stages = [(e["stage"], e["generation"]) for e in curve]
    assert stages == [("bc", 0), ("dagger", 1), ("es", 1), ("es", 2)]
    assert record["env_steps"] == curve[-1]["env_steps"] > 0
    for e in curve:
        assert len(e["validation_group_ratios"]) == 2
        assert e["validation_ratio"] == max(e["validation_group_ratios"])
    best = min(curve, key=lambda e: e["validation_ratio"])
    assert record["validation"]["chosen"] == best["snapshot"]
    for name in (WEIGHTS_FILE, HEAD_FILE):
        assert (out / name).read_bytes() == (out / best["snapshot"] / name).read_bytes()


def test_a_run_is_reproducible_from_its_seed(run: Path) -> None:
    for name in (WEIGHTS_FILE, HEAD_FILE):
        assert (run / "a" / name).read_bytes() == (run / "b" / name).read_bytes()


def test_timesteps_caps_the_es_steps(tmp_path: Path) -> None:
    done = _train(tmp_path, "capped", timesteps=1000)
    assert done.returncode == 0, done.stderr
    record = json.loads((tmp_path / "capped" / "train.json").read_text())
    assert record["env_steps"] == 0
    assert [e["stage"] for e in record["validation"]["curve"]] == ["bc", "dagger"]
    assert "--timesteps 1,000 is less than one ES generation" in done.stderr


def test_zero_error_gives_the_reference_velocities_exactly(run: Path) -> None:
    policy = load_nmpc_distill(run / "a")
    reference = np.array([[0.0, 0.0, 0.0, 0.3, 0.1], [0.0, 0.0, 0.0, -0.2, -0.3]])
    # the first step (no twist measured yet, the last input the reference's)
    np.testing.assert_array_equal(policy.act(reference), reference[:, 3:])
    # then at zero error along the reference: the twist measured is the
    # reference's (to rounding) and the last input too
    for _ in range(4):
        np.testing.assert_allclose(policy.act(reference), reference[:, 3:], atol=1e-12)
    # an error moves it
    moved = reference + [0.2, -0.1, 0.3, 0.0, 0.0]
    assert not np.allclose(policy.act(moved), reference[:, 3:])
    policy.reset()
    assert policy.act(reference[0]).shape == (2,)
    out = policy({"robot_2": reference[0], "robot_3": reference[1]})
    assert set(out) == {"robot_2", "robot_3"}


def test_the_features_measure_the_twist_nmpc_measures() -> None:
    # nmpc on a short episode; the history fed the same observations and
    # inputs sees the twist nmpc gates: measured when steady, else observed
    env = BatchedFormationEnv(1, "random", [{}], auto_reset=False)
    obs = env.reset(seed=[7]).reshape(-1, 5)
    nmpc, history = NMPCPolicy(), TwistHistory()
    previous = applied = before = None
    used = 0
    for _ in range(30):
        observed = np.column_stack((obs[:, 3], np.zeros(len(obs)), obs[:, 4]))
        twist = history.features(obs)[:, 5:8] * FEATURE_SCALE[5:8] + observed
        expected = observed
        if previous is not None and applied is not None:
            measured = measured_twist(previous, obs[:, :3], applied, 0.1)
            ok = np.all(np.abs(measured) <= 2.0, axis=-1)
            ok &= before is not None and np.all(
                np.abs(measured - before) <= 0.05, axis=-1
            )
            expected = np.where(ok[:, None], measured, observed)
            before, used = measured, used + int(ok.sum())
        np.testing.assert_allclose(twist, expected, atol=1e-6)
        action = nmpc.act(obs)
        previous, applied = obs[:, :3].copy(), action.copy()
        history.update(obs, action)
        obs = env.step(action[None]).observation.reshape(-1, 5)
    assert used > 0  # the measurement was used on some steps


def test_nmpc_in_the_shadow_is_told_the_applied_inputs() -> None:
    obs = np.array([[0.3, -0.2, 0.1, 0.3, 0.0], [-0.1, 0.2, 0.0, 0.3, 0.1]])
    told, own = NMPCPolicy(), NMPCPolicy()
    told.act(obs)
    own.act(obs)
    told.record_applied(obs, np.zeros((2, 2)))
    later = obs + [0.01, 0.0, 0.0, 0.0, 0.0]
    assert not np.allclose(told.act(later), own.act(later))
    with pytest.raises(ValueError, match="rows of the last act"):
        told.record_applied(obs[:1], np.zeros((1, 2)))
    with pytest.raises(ValueError, match="rows of the last act"):
        told.record_applied(obs, np.zeros((3, 2)))


def test_save_and_load_round_trip_and_bad_agents_are_refused(tmp_path: Path) -> None:
    vector = initial_vector([8, 4], 0) + 0.1
    save_nmpc_distill(tmp_path / "ok", vector, [8, 4])
    loaded = load_nmpc_distill(tmp_path / "ok")
    assert isinstance(loaded, NMPCDistillPolicy)
    np.testing.assert_array_equal(loaded.vector, vector)
    assert sum(int(np.prod(s)) for s in shapes([8, 4])) == vector.size
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / WEIGHTS_FILE).write_bytes((tmp_path / "ok" / WEIGHTS_FILE).read_bytes())
    (bad / HEAD_FILE).write_text(json.dumps({"kind": KIND, "hidden": [8, 4], "x": 1}))
    with pytest.raises(ValueError, match="unknown key"):
        load_nmpc_distill(bad)
    (bad / HEAD_FILE).write_text(json.dumps({"kind": KIND, "hidden": [8, 5]}))
    with pytest.raises(ValueError, match="not a valid nmpc-distill network"):
        load_nmpc_distill(bad)
    (bad / WEIGHTS_FILE).write_bytes(b"not safetensors")
    with pytest.raises(ValueError, match="not a valid nmpc-distill network"):
        load_nmpc_distill(bad)
    (bad / WEIGHTS_FILE).unlink()
    with pytest.raises(FileNotFoundError, match="no policy.safetensors"):
        load_nmpc_distill(bad)
    with pytest.raises(ValueError, match="parameter vectors"):
        NMPCDistillPolicy(np.zeros(10), [8])
    with pytest.raises(ValueError, match="finite"):
        NMPCDistillPolicy(np.full(vector.size, np.nan), [8, 4])


def test_bad_configs_and_scenarios_are_refused(tmp_path: Path) -> None:
    config = tmp_path / "c.yaml"
    config.write_text("es_population: 3\n")
    with pytest.raises(ValueError, match="even"):
        NMPCDistillConfig.from_yaml(config)
    config.write_text("late_weight: 1\n")
    with pytest.raises(ValueError, match="unknown key"):
        NMPCDistillConfig.from_yaml(config)
    config.write_text("es_sigma: 0\n")
    with pytest.raises(ValueError, match="es_sigma must be a number > 0"):
        NMPCDistillConfig.from_yaml(config)
    done = _train(tmp_path, "c", "--scenario", "paper")
    assert done.returncode != 0 and "random" in done.stderr


def test_episodes_of_several_sizes_run_one_batch_per_size() -> None:
    # two networks on episodes of 3, 4 and 3 robots: every cost is that of
    # the network alone on that episode alone, member by member, in order
    options = [{}, {"n_robots": 4}, {"initial_noise": (1.0, 1.2)}]
    seeds = [11, 12, 13]
    vectors = np.stack([initial_vector([8], 0) + 0.05, initial_vector([8], 1)])
    episodes = SizedEpisodes(options, members=2)
    assert len(episodes.parts) == 2
    got = episodes.rollout(seeds, vectors, [8])
    for p in range(2):
        for i, (opts, seed) in enumerate(zip(options, seeds, strict=True)):
            env = BatchedFormationEnv(1, "random", [opts], auto_reset=False)
            alone = rollout(env, [seed], vectors[p : p + 1], [8])
            assert got.cost[p * 3 + i] == pytest.approx(alone.cost[0], rel=1e-12)
    steps = 0
    for opts, seed in zip(options, seeds, strict=True):
        env = BatchedFormationEnv(1, "random", [opts], auto_reset=False)
        env.reset(seed=[seed])
        steps += int(env.episode_steps[0]) * env.n_agents
    assert got.steps == 2 * steps == episodes.env_steps(seeds)


def test_a_recipe_may_mix_formation_sizes(tmp_path: Path) -> None:
    mixed = TINY.replace(
        "scenario_options: [{}, {initial_noise: [1.0, 1.2]}]",
        "scenario_options: [{}, {n_robots: 5}]",
    )
    done = _train(tmp_path, "mixed", recipe=mixed)
    assert done.returncode == 0, done.stderr
    record = json.loads((tmp_path / "mixed" / "train.json").read_text())
    assert record["config"]["scenario_options"] == [{}, {"n_robots": 5}]
    for entry in record["validation"]["curve"]:
        assert len(entry["validation_group_ratios"]) == 2
    policy = load_nmpc_distill(tmp_path / "mixed")
    env = BatchedFormationEnv(1, "random", [{"n_robots": 5}], auto_reset=False)
    obs = env.reset(seed=[3])
    assert policy.act(obs).shape == (1, 4, 2)
