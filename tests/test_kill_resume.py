"""`formation train` killed with SIGKILL at random moments, resumed each time.

Ten kills, each followed by ``--resume``: the run ends in the model of a run
never stopped, bit for bit (the actor file, the normalization statistics,
every tensor of the policy and of the optimizer), with no process left
behind (the prefetch worker ends with its parent) and no stray file (no
temporary file in the run's directories, nothing in the temporary directory).
A tiny budget: the whole test takes about a minute.
"""

from __future__ import annotations

import io
import json
import os
import random
import signal
import subprocess
import sys
import time
import zipfile

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

TINY = (
    "num_formations: 4\nn_steps: 32\nbatch_size: 64\nn_epochs: 1\ncheckpoint_every: 1\n"
)
ROLLOUT = 4 * 2 * 32  # steps per rollout (4 formations of 2 followers, 32 steps)
# 96 rollouts (24,576 steps, ~3 s of training after a ~4 s start here): ten
# lives of at most 3 rollouts each, plus what a fast machine trains in the
# moment before a kill, stay well inside it, so no life ends before its kill
# on a quick idle CPU (32 rollouts once ran out on one)
STEPS = 96 * ROLLOUT
# a life's kill waits for at most this many rollouts short of the budget
MARGIN = 32 * ROLLOUT
KILLS = 10


def command(out, config, resume):
    return [
        sys.executable,
        "-m",
        "formation_env.cli",
        "train",
        "--scenario",
        "random",
        "--timesteps",
        str(STEPS),
        "--seed",
        "5",
        "--config",
        str(config),
        "--out",
        str(out),
        "--no-progress",
    ] + ["--resume", "--trust-pickles"] * resume


def start(out, config, tmpdir, resume):
    env = {**os.environ, "TMPDIR": str(tmpdir), "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        command(out, config, resume),
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,  # its own process group: the worker is in it
    )


def checkpoint_steps(latest):
    try:
        return json.loads(latest.read_text())["steps"]
    except (OSError, ValueError, KeyError):
        return 0


def group_gone(pgid, seconds=10.0):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


def model_of(out):
    with zipfile.ZipFile(out / "model.zip") as archive:
        policy = torch.load(io.BytesIO(archive.read("policy.pth")), weights_only=True)
        optimizer = torch.load(
            io.BytesIO(archive.read("policy.optimizer.pth")), weights_only=True
        )
    return (
        (out / "policy.safetensors").read_bytes(),
        (out / "policy.json").read_text(),
        policy,
        optimizer,
    )


def same_tensors(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same_tensors(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(
            same_tensors(x, y) for x, y in zip(a, b, strict=True)
        )
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    return a == b


def stray_files(out, tmpdir):
    stray = [p for p in out.rglob(".*.tmp*")]
    # the prefetcher's shared file and overflow tables (torch keeps a cache there)
    stray += list(tmpdir.glob("formation-env-*"))
    return stray


def test_killed_ten_times_and_resumed_ends_in_the_uninterrupted_model(tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY)
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    straight = tmp_path / "straight"
    done = subprocess.run(
        command(straight, config, False),
        env={**os.environ, "TMPDIR": str(tmpdir)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr

    rng = random.Random(12)
    out = tmp_path / "killed"
    latest = out / "checkpoints" / "latest.json"
    progress = []
    for kill in range(KILLS):
        resume = (out / "checkpoints" / "run.json").is_file()
        before = checkpoint_steps(latest)
        process = start(out, config, tmpdir, resume)
        if rng.random() < 0.3:  # during the start-up (imports, loading)
            time.sleep(rng.uniform(0.1, 3.0))
        else:  # a moment after 1 to 3 more rollouts: mid-rollout, mid-write
            target = min(before + ROLLOUT * rng.randint(1, 3), STEPS - MARGIN)
            deadline = time.monotonic() + 60
            while checkpoint_steps(latest) < target and process.poll() is None:
                assert time.monotonic() < deadline, "no progress in 60 s"
                time.sleep(0.01)
            time.sleep(rng.uniform(0.0, 0.15))
        assert process.poll() is None, f"life {kill} ended before its kill"
        os.killpg(process.pid, signal.SIGKILL)
        process.communicate(timeout=30)
        assert group_gone(process.pid), f"kill {kill}: a process outlived its parent"
        progress.append(checkpoint_steps(latest))
    last = start(out, config, tmpdir, (out / "checkpoints" / "run.json").is_file())
    stdout, stderr = last.communicate(timeout=120)
    assert last.returncode == 0, stderr.decode()
    assert group_gone(last.pid)

    assert not stray_files(out, tmpdir), stray_files(out, tmpdir)
    assert not stray_files(straight, tmpdir)
    a, b = model_of(straight), model_of(out)
    assert a[0] == b[0], "policy.safetensors differs"
    assert a[1] == b[1], "the normalization statistics differ"
    assert same_tensors(a[2], b[2]), "the policy's tensors differ"
    assert same_tensors(a[3], b[3]), "the optimizer's state differs"
    assert len(progress) == KILLS and progress[-1] > 0, progress
    print(f"checkpoint step after each of the {KILLS} kills: {progress}")
