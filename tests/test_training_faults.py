"""Training runs meeting old runs, other runs, corrupt files, signals (tiny budgets)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("stable_baselines3")

from formation_env.agents.checkpoints import existing_checkpoints, save_checkpoint  # noqa: E402
from formation_env.agents.training import (  # noqa: E402
    TrainConfig,  # noqa: E402
    latest_checkpoint,
    make_vec_env,
    train,
)
from formation_env.storage.output_folder import DirectoryBusyError, folder_lock  # noqa: E402

TINY = (
    "num_formations: 4\nn_steps: 32\nbatch_size: 64\nn_epochs: 1\ncheckpoint_every: 1\n"
)
ROLLOUT = 4 * 2 * 32  # steps per rollout
RESUME = {"resume": True, "trust_pickles": True}
"""Resume a run made here (its checkpoints are pickles: --trust-pickles)."""


@pytest.fixture
def config(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    return path


def killed_run(tmp_path, config, steps=3 * ROLLOUT):
    """A run's directory as a kill leaves it: checkpoints, no trained agent."""
    out = tmp_path / "run"
    train("random", steps, out, seed=1, config=config, progress=False)
    for name in ("model.zip", "policy.json", "policy.safetensors", "train.json"):
        (out / name).unlink()
    return out


# ------------------------------------------------------------------ item 3


def test_a_fresh_run_refuses_a_killed_runs_checkpoints(tmp_path, config):
    out = killed_run(tmp_path, config)
    before = sorted(p.name for p in (out / "checkpoints").iterdir())
    with pytest.raises(FileExistsError, match="--resume to carry it on, --overwrite"):
        train("random", ROLLOUT, out, seed=1, config=config, progress=False)
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == before
    # still resumable
    assert latest_checkpoint(out / "checkpoints")[0] == 3 * ROLLOUT
    # --overwrite starts over
    result = train(
        "random", ROLLOUT, out, seed=1, config=config, progress=False, overwrite=True
    )
    assert result.timesteps == ROLLOUT
    assert [s for s, _ in existing_checkpoints(out / "checkpoints")] == [ROLLOUT]


def test_pruning_never_removes_the_checkpoint_latest_names(tmp_path, config):
    out = killed_run(tmp_path, config)
    folder = out / "checkpoints"
    # foreign checkpoints with higher step numbers (another run's, say)
    steps, stem = latest_checkpoint(folder)
    for fake in (9_000_000, 9_000_001, 9_000_002):
        for suffix in (".zip", ".pkl", ".state.pkl"):
            shutil.copy(f"{stem}{suffix}", folder / f"step_{fake:010d}{suffix}")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    cfg = TrainConfig.from_yaml(config)
    venv = VecNormalize(VecMonitor(make_vec_env("random", cfg, 0)))
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, device="cpu")
    model.num_timesteps = 5 * ROLLOUT
    written = save_checkpoint(model, venv, folder)
    venv.close()
    latest = json.loads((folder / "latest.json").read_text())
    assert latest["stem"] == written.name
    for suffix in (".zip", ".pkl", ".state.pkl"):
        assert (folder / f"{written.name}{suffix}").is_file()


# ------------------------------------------------------------------ item 5


def test_two_runs_on_one_out_are_refused(tmp_path, config):
    out = tmp_path / "run"
    with folder_lock(out, "test"):
        with pytest.raises(DirectoryBusyError, match="in use by another"):
            train("random", ROLLOUT, out, seed=1, config=config, progress=False)
    assert not (out / "model.zip").exists()


# ------------------------------------------------------------------ item 7


def test_resume_refuses_another_setup_and_keeps_the_commands(tmp_path, config):
    out = killed_run(tmp_path, config)
    other = tmp_path / "other.yaml"
    other.write_text(TINY.replace("n_epochs: 1", "n_epochs: 2"))
    with pytest.raises(ValueError, match="n_epochs"):
        train("random", 6 * ROLLOUT, out, seed=1, config=other, **RESUME)
    with pytest.raises(ValueError, match="seed was 1, now 2"):
        train("random", 6 * ROLLOUT, out, seed=2, config=config, **RESUME)
    result = train(
        "random",
        4 * ROLLOUT,
        out,
        seed=1,
        config=config,
        **RESUME,
        progress=False,
        command="second",
    )
    assert result.steps_this_run == ROLLOUT and result.timesteps == 4 * ROLLOUT
    record = json.loads((out / "train.json").read_text())
    commands = record["commands"]
    assert [c["from_step"] for c in commands] == [0, 3 * ROLLOUT]
    assert commands[1]["command"] == "second" and record["command"] != "second"
    assert record["config"]["n_epochs"] == 1


# ----------------------------------------------------------------- item 17


def test_corrupt_checkpoint_files_fall_back_to_one_that_loads(tmp_path, config):
    out = killed_run(tmp_path, config)
    folder = out / "checkpoints"
    found = existing_checkpoints(folder)
    assert [s for s, _ in found] == [3 * ROLLOUT, 2 * ROLLOUT, ROLLOUT]
    newest = found[0][1]
    # a truncated newest model and a latest.json of the wrong kinds
    zipped = newest.with_suffix(".zip")
    zipped.write_bytes(zipped.read_bytes()[:1000])
    notes = []
    for latest in ("[1, 2]", '{"steps": 768}', '{"steps": -5, "stem": "x"}', None):
        if latest is None:
            (folder / "latest.json").unlink()
        else:
            (folder / "latest.json").write_text(latest)
        result = train(
            "random",
            3 * ROLLOUT,
            out,
            seed=1,
            config=config,
            **RESUME,
            progress=False,
            log=notes.append,
        )
        assert result.timesteps == 3 * ROLLOUT
        assert any(str(zipped) in note for note in notes), notes
        assert any("step_0000000512" in note for note in notes), notes
        zipped.write_bytes(zipped.read_bytes()[:1000])  # truncated again
        notes.clear()
    # a model whose own step count is not its name's is skipped, named
    shutil.copy(found[2][1].with_suffix(".zip"), found[1][1].with_suffix(".zip"))
    zipped.unlink()
    train("random", 3 * ROLLOUT, out, seed=1, config=config, **RESUME, log=notes.append)
    assert any("the model is at step 256, its name says 512" in n for n in notes), notes


# ----------------------------------------------------------------- item 19


def test_options_reach_the_training_env_and_are_recorded(tmp_path, config):
    cfg = TrainConfig.from_yaml(config)
    venv = make_vec_env("random", cfg, 0, {"pose_noise": 0.1, "n_robots": 4})
    try:
        assert venv.batch.config.realism.pose_noise == (0.1, 0.1, 0.1)
        assert venv.batch.n_robots == 4
    finally:
        venv.close()


def cli(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "formation_env.cli", "train", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_the_train_command_refuses_bad_options_and_rllib_flags(tmp_path, config):
    base = ["--timesteps", "256", "--out", str(tmp_path / "r"), "--config", str(config)]
    bogus = cli(*base, "--option", "bogus=1")
    assert bogus.returncode == 2 and "bogus" in bogus.stderr
    assert "Traceback" not in bogus.stderr
    rllib = cli(*base, "--policies", "per-follower", "--iterations", "3")
    assert rllib.returncode == 2
    assert "--policies, --iterations: for --backend rllib only" in rllib.stderr
    assert not (tmp_path / "r" / "model.zip").exists()


# ----------------------------------------------------------------- item 12


def test_sigterm_stops_with_one_line_and_a_resumable_checkpoint(tmp_path, config):
    out = tmp_path / "run"
    process = subprocess.Popen(
        [sys.executable, "-m", "formation_env.cli", "train", "--timesteps", "200000"]
        + ["--out", str(out), "--config", str(config), "--no-progress"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not (out / "checkpoints" / "latest.json").exists():
        assert time.monotonic() < deadline and process.poll() is None
        time.sleep(0.1)
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    assert "interrupted at step" in lines[0] and "continue with --resume" in lines[0]
    assert not list(out.rglob(".*.tmp*"))


def test_stale_temporary_files_are_removed_at_the_next_start(tmp_path, config):
    out = killed_run(tmp_path, config)
    stale = [out / ".model.zip.abc123.tmp.zip", out / "checkpoints" / ".x.tmp.pkl"]
    for path in stale:
        path.write_bytes(b"half")
    train("random", 3 * ROLLOUT, out, seed=1, config=config, **RESUME, progress=False)
    assert not any(path.exists() for path in stale)


# ---------------------------------------------------------------- item 11


def test_a_stopped_worker_does_not_keep_close_waiting():
    from formation_env.model.unicycle import PAPER_LIMITS
    from formation_env.sim.episodes import EpisodeSource
    from formation_env.sim.prefetch import STOP_SECONDS, EpisodePrefetcher

    source = EpisodeSource("random", {}, 0.05, PAPER_LIMITS)
    prefetcher = EpisodePrefetcher([source])
    process = prefetcher._process
    os.kill(process.pid, signal.SIGSTOP)
    started = time.monotonic()
    prefetcher.close()
    assert time.monotonic() - started < 3 * STOP_SECONDS + 2
    assert not process.is_alive()


# ----------------------------------------------------------------- item 10

UNGUARDED = """
import numpy as np
from formation_env.batch import BatchedFormationEnv

env = BatchedFormationEnv(8, "random", prefetch=True)
for seed in range(20):  # every reset takes the formations' next episodes
    env.reset(seed=seed)
    env.step(np.zeros((8, env.n_agents, 2)))
env.close()
print("done", env.episode_count.sum())
"""


@pytest.mark.parametrize("how", ["file", "stdin"])
def test_a_script_without_the_main_guard_does_not_hang(tmp_path, how):
    script = tmp_path / "unguarded.py"
    script.write_text(UNGUARDED)
    args = [sys.executable, str(script)] if how == "file" else [sys.executable, "-"]
    done = subprocess.run(
        args,
        input=UNGUARDED if how == "stdin" else None,
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    assert "done 160" in done.stdout


def test_a_worker_that_ends_before_sending_anything_is_said_once():
    import numpy as np

    from formation_env.model.unicycle import PAPER_LIMITS
    from formation_env.sim.episodes import EpisodeSource
    from formation_env.sim.prefetch import EpisodePrefetcher

    source = EpisodeSource("random", {}, 0.1, PAPER_LIMITS)
    prefetcher = EpisodePrefetcher([source])
    os.kill(prefetcher._process.pid, signal.SIGKILL)
    prefetcher._process.join(timeout=10)
    rng, alone = np.random.default_rng(3), np.random.default_rng(3)
    with pytest.warns(RuntimeWarning, match='the `if __name__ == "__main__":` guard'):
        for _ in range(3):  # drawn in place: the same episodes
            episode = prefetcher.take(0, rng)
            np.testing.assert_array_equal(episode.poses, source.draw(alone).poses)
    prefetcher.close()
