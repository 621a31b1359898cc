"""``formation train --backend rllib --address``: a real Ray cluster, as users run one.

The module starts its own one-node cluster with ``ray start --head`` (its own
temp dir, GCS and Ray Client ports, 2 CPUs, a token of its own) in a process
group of its own, and stops that group at the end: never ``ray stop``, which
would stop every Ray on the machine. Every process of it, and the training
command, listen and connect on 127.0.0.1 only; the test reads their sockets
from ``/proc`` and says which one is not. Ray takes the host's interface
address even for ``--node-ip-address=127.0.0.1`` unless
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (Ray's single-machine mode: the
node's address is the loopback's).

Needs the ``rllib`` extra (``make test-rllib``); skipped where Ray RLlib is
absent. About 40 s on a quiet 2-core machine, most of it Ray starting.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("ray.rllib")

from formation_env.agents.rllib import RLLIB_POLICY_FILE, cluster  # noqa: E402
from formation_env.agents.rllib.training import train_rllib  # noqa: E402
from formation_env.cli import main as formation  # noqa: E402

BIN = Path(sys.executable).parent
LOOPBACK = {"127.0.0.1", "::ffff:127.0.0.1", "::1"}
TCP_STATES = {"01": "ESTABLISHED", "0A": "LISTEN"}


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def loopback_env(token: str) -> dict[str, str]:
    """The environment of every Ray process here: loopback, own token, no address."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env.update(
        RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0",  # node IP = 127.0.0.1
        RAY_AUTH_TOKEN=token,
        RAY_USAGE_STATS_ENABLED="0",
    )
    return env


def _address(hex_address: str) -> str:
    """``/proc/net/tcp{,6}``'s ``ADDR:PORT`` hex as an IP address."""
    raw = bytes.fromhex(hex_address.split(":")[0])
    if len(raw) == 4:
        return socket.inet_ntop(socket.AF_INET, raw[::-1])
    words = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
    return socket.inet_ntop(socket.AF_INET6, words)


def group_pids(pgid: int) -> list[int]:
    """The processes of process group ``pgid`` and all their descendants.

    (Ray's workers may run in groups of their own, as children of the raylet.)
    """
    parent, group = {}, {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except (FileNotFoundError, ProcessLookupError):
                continue
            state, ppid, pgrp = stat[stat.rindex(")") + 2 :].split()[:3]
            if state != "Z":  # a zombie is gone, only not reaped yet
                parent[int(entry.name)], group[int(entry.name)] = int(ppid), int(pgrp)
    found = {pid for pid, g in group.items() if g == pgid}
    grown = True
    while grown:
        more = {pid for pid, p in parent.items() if p in found} - found
        found |= more
        grown = bool(more)
    return sorted(found)


def sockets_of(pids: list[int]) -> list[tuple[int, str, str, str, str]]:
    """``(pid, process name, state, local IP, remote IP)`` of their TCP sockets."""
    owner = {}
    for pid in pids:
        try:
            name = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode()
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("socket:["):
                    owner[target[8:-1]] = (pid, name)
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            local, remote, state, inode = fields[1], fields[2], fields[3], fields[9]
            if inode in owner and state in TCP_STATES:
                pid, name = owner[inode]
                found.append(
                    (pid, name, TCP_STATES[state], _address(local), _address(remote))
                )
    return found


def off_loopback(found) -> list[tuple[int, str, str, str, str]]:
    return [
        s
        for s in found
        if s[3] not in LOOPBACK or (s[2] == "ESTABLISHED" and s[4] not in LOOPBACK)
    ]


class Cluster:
    """A one-node Ray cluster of this test, in a process group of its own."""

    def __init__(self) -> None:
        self.token = secrets.token_hex(32)
        self.env = loopback_env(self.token)
        # Short: Ray's socket paths under it must fit a Unix socket's 107 bytes.
        self.temp = Path(tempfile.mkdtemp(prefix="ray-", dir="/tmp"))
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        start = subprocess.Popen(
            [
                str(BIN / "ray"),
                "start",
                "--head",
                "--node-ip-address=127.0.0.1",
                f"--port={self.port}",
                f"--ray-client-server-port={free_port()}",
                f"--temp-dir={self.temp}",
                "--num-cpus=2",
                "--include-dashboard=false",
                "--disable-usage-stats",
            ],
            env=self.env,
            start_new_session=True,  # its own group: stopped whole, and alone
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.pgid = start.pid
        try:
            output, _ = start.communicate(timeout=180)
        except subprocess.TimeoutExpired:
            self.stop()
            raise
        if start.returncode != 0:
            self.stop()
            raise RuntimeError(f"ray start failed:\n{output}")

    def pids(self) -> list[int]:
        return group_pids(self.pgid)

    def alive(self) -> bool:
        """Whether its GCS still answers."""
        try:
            with socket.create_connection(("127.0.0.1", self.port), timeout=5):
                return True
        except OSError:
            return False

    def stop(self) -> None:
        """SIGTERM to its processes, then SIGKILL to what is left of them."""
        for sig, wait in ((signal.SIGTERM, 2.0), (signal.SIGKILL, 5.0)):
            for pid in self.pids():
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            while self.pids() and time.monotonic() < deadline:
                time.sleep(0.2)


@pytest.fixture(scope="module")
def ray_cluster():
    head = Cluster()
    try:
        yield head
    finally:
        head.stop()
        shutil.rmtree(head.temp, ignore_errors=True)  # its logs and sockets
    assert not head.pids(), "the cluster's processes outlived it"


def train(cluster_: Cluster, out: Path, *extra: str) -> subprocess.Popen:
    argv = [str(BIN / "formation"), "train", "--backend", "rllib", "--scenario"]
    argv += ["paper", "--address", cluster_.address, "--out", str(out), *extra]
    return subprocess.Popen(
        argv,
        env=cluster_.env,
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


class Waiting:
    """A run whose 2 env runners find 1 free CPU; SIGTERM once it says it waits."""

    def __init__(self, cluster_: Cluster, out: Path) -> None:
        self.run = train(cluster_, out, "--num-env-runners", "2", "--iterations", "1")
        self.lines: list[str] = []
        self.reader = threading.Thread(
            target=lambda: self.lines.extend(self.run.stderr), daemon=True
        )
        self.reader.start()
        self.stopped = False

    def poll(self) -> bool:
        """Send SIGTERM once it said it waits; True once it has ended."""
        said = any(line.startswith("waiting for CPUs") for line in self.lines)
        if said and not self.stopped:
            os.kill(self.run.pid, signal.SIGTERM)  # as Ctrl-C (the other: SIGINT)
            self.stopped = True
        ended = self.run.poll() is not None
        assert self.stopped or not ended, self.lines  # it ended unasked
        return ended

    def stderr(self) -> str:
        self.reader.join(timeout=10)
        return "".join(self.lines)

    def kill(self) -> None:
        if self.run.poll() is None:
            os.killpg(self.run.pid, signal.SIGKILL)
            self.run.wait()


@pytest.mark.slow
def test_every_process_of_the_cluster_is_on_the_loopback(ray_cluster):
    found = sockets_of(ray_cluster.pids())
    assert any(s[2] == "LISTEN" and s[1].endswith("gcs_server") for s in found)
    assert not off_loopback(found), off_loopback(found)


@pytest.mark.slow
def test_training_on_the_cluster_then_ctrl_c(ray_cluster, tmp_path):
    """An env runner on the cluster, a checkpoint, then Ctrl-C: one line, 130.

    Meanwhile a second run asks for 2 env runners where 1 CPU is free: it
    says what it waits for, and SIGTERM ends it with one line too.
    """
    out = tmp_path / "run"
    run = train(
        ray_cluster,
        out,
        *("--num-env-runners", "1", "--iterations", "1000", "--seed", "2"),
        *("--train-batch-size", "200", "--checkpoint-every", "1", "--no-progress"),
    )
    seen, names, waiting = [], set(), None
    try:
        deadline = time.monotonic() + 240
        while not (
            (out / RLLIB_POLICY_FILE).is_file() and waiting and waiting.poll()
        ):
            assert run.poll() is None, run.communicate()
            assert time.monotonic() < deadline, "no checkpoint in 240 s"
            pids = ray_cluster.pids() + group_pids(run.pid)
            found = sockets_of(pids)
            seen += off_loopback(found)
            names.update(
                Path(f"/proc/{p}/cmdline").read_bytes()[:40]
                for p in ray_cluster.pids()
                if Path(f"/proc/{p}/cmdline").exists()
            )
            if waiting is None and any(b"MultiAgentEnvRunner" in n for n in names):
                # The first run's env runner holds 1 of the 2 CPUs from now on.
                waiting = Waiting(ray_cluster, tmp_path / "waiting")
            elif waiting is not None:
                waiting.poll()
            time.sleep(0.5)
        os.kill(run.pid, signal.SIGINT)
        stdout, stderr = run.communicate(timeout=120)
        assert waiting.run.returncode == 130, waiting.stderr()
        waiting_stderr = waiting.stderr()
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
            run.wait()
        if waiting is not None:
            waiting.kill()
    # The second run, its runners short of CPUs: it said so, then SIGTERM.
    assert re.search(
        r"^waiting for CPUs: 2 env runners need 2 and the Ray cluster has 1 of 2 "
        r"free \(other jobs hold the rest; `ray status` shows them\); Ctrl-C stops$",
        waiting_stderr,
        re.MULTILINE,
    ), waiting_stderr
    assert waiting_stderr.strip().splitlines()[-1] == (
        "formation train: interrupted after 0 iterations; no checkpoint yet "
        "(--checkpoint-every N saves one as it goes)"
    )
    assert not seen, seen
    assert run.returncode == 130, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("formation train: interrupted after "), stderr
    assert f"is {out.resolve()} (evaluate with --trust-pickles)" in last
    assert "Traceback" not in stderr
    record = json.loads((out / RLLIB_POLICY_FILE).read_text())
    assert record["address"] == ray_cluster.address
    assert record["num_env_runners"] == 1 and record["iterations"] >= 1
    assert ray_cluster.alive()  # Ctrl-C left the cluster, it did not stop it


@pytest.mark.slow
def test_more_env_runners_than_the_cluster_has_cpus(ray_cluster, tmp_path):
    flags = ("--num-env-runners", "3", "--iterations", "1")
    run = train(ray_cluster, tmp_path / "x", *flags)
    _, stderr = run.communicate(timeout=180)
    assert run.returncode == 2, stderr
    assert stderr.strip().splitlines()[-1] == (
        "formation train: error: --num-env-runners 3 needs 3 CPUs (1 per env "
        "runner) and the Ray cluster has 2 in all (2 free): ask for at most 2, "
        "or add nodes (`ray start --address=HEAD:PORT` on each)"
    )
    assert not (tmp_path / "x").exists()
    assert ray_cluster.alive()


# --------------------------------------------- refusals before any Ray work


def test_nobody_at_the_address_is_one_line(tmp_path, capsys):
    port = free_port()  # closed again: nothing listens there
    argv = ["train", "--backend", "rllib", "--iterations", "1"]
    with pytest.raises(SystemExit) as stop:
        formation(argv + ["--address", f"127.0.0.1:{port}", "--out", str(tmp_path)])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(
        f"formation train: error: --address 127.0.0.1:{port}: no Ray cluster "
        "answers there (Connection refused); start one with `ray start --head`"
    )


@pytest.mark.parametrize(
    "flags, message",
    [
        (
            ["--address", "auto", "--num-cpus", "2"],
            "--num-cpus: not with --address (the cluster's nodes set their CPUs "
            "with `ray start --num-cpus`); give one or the other",
        ),
        (
            ["--address", "head-node"],
            "--address 'head-node': give auto, HOST:PORT (the head's GCS port, "
            "6379 by default) or ray://HOST:PORT (Ray Client, 10001 by default)",
        ),
        (["--num-cpus", "0"], "num_cpus must be a positive integer, got 0"),
    ],
)
def test_bad_cluster_options_are_refused_first(flags, message, tmp_path, capsys):
    argv = ["train", "--backend", "rllib", "--iterations", "1", "--out"]
    with pytest.raises(SystemExit) as stop:
        formation(argv + [str(tmp_path / "o"), *flags])
    assert stop.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"formation train: error: {message}"
    )
    assert not (tmp_path / "o").exists()


def test_no_cluster_for_auto_is_one_line(monkeypatch, tmp_path):
    """Ray's own error for ``auto`` with no cluster, as Ray 2.61 raises it."""
    import ray

    def no_cluster(**kwargs):
        raise ConnectionError(
            "Could not find any running Ray instance. Please specify the one to "
            "connect to by setting `--address` flag or `RAY_ADDRESS` environment "
            "variable.\n(and 30 lines more)"
        )

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", no_cluster)
    with pytest.raises(ValueError) as refused:
        train_rllib("paper", tmp_path / "o", iterations=1, address="auto", log=None)
    assert str(refused.value) == (
        "--address auto: cannot join the Ray cluster: Could not find any running "
        "Ray instance. Please specify the one to connect to by setting `--address` "
        "flag or `RAY_ADDRESS` environment variable."
    )


def test_ray_client_without_grpc_names_the_extra(monkeypatch, tmp_path):
    real = cluster.importlib.util.find_spec
    monkeypatch.setattr(
        cluster.importlib.util,
        "find_spec",
        lambda name, *a: None if name == "grpc" else real(name, *a),
    )
    with pytest.raises(ImportError, match=r'pip install "ray\[client\]"'):
        cluster.start_ray("ray://127.0.0.1:10001", None)


# ------------------------------------------------ what the run says as it goes


def test_the_pending_notice_says_what_the_runners_wait_for():
    lines = []
    notice = cluster.PendingRunnersNotice(
        3, 1.0, lines.append, period=0.05, cpus=lambda: (1.0, 4.0)
    )
    with notice:
        time.sleep(0.18)
    count = len(lines)
    time.sleep(0.1)
    assert lines[0] == (
        "waiting for CPUs: 3 env runners need 3 and the Ray cluster has 1 of 4 "
        "free (other jobs hold the rest; `ray status` shows them); Ctrl-C stops"
    )
    assert 2 <= count <= 5 and len(lines) == count  # none after the build
    assert lines[1].startswith("still waiting for CPUs for 3 env runners (0 s)")
    assert not notice._thread.is_alive()
    enough, quiet = [], []
    with cluster.PendingRunnersNotice(3, 1.0, enough.append, 0.01, lambda: (3, 4)):
        time.sleep(0.05)
    with cluster.PendingRunnersNotice(0, 1.0, quiet.append, 0.01, lambda: (0, 4)):
        time.sleep(0.05)  # the driver samples: nothing to wait for
    assert enough == [] and quiet == []


class FakeGroup:
    def __init__(self) -> None:
        self.healthy, self.total, self.restarts = 2, 2, 0

    def num_healthy_remote_workers(self) -> int:
        return self.healthy

    def num_remote_workers(self) -> int:
        return self.total

    def num_remote_worker_restarts(self) -> int:
        return self.restarts


def test_runner_failures_and_restarts_are_lines_of_the_log():
    algo = type("Algo", (), {})()
    algo.env_runner_group = FakeGroup()
    health = cluster.RunnerHealth(algo)
    assert health.check(algo, 1) == []
    algo.env_runner_group.healthy = 1
    assert health.check(algo, 2) == [
        "iteration 2: 1 of 2 env runners failed (Ray's error lines above); the "
        "run carries on with 1 while RLlib restarts them"
    ]
    assert health.check(algo, 3) == []
    algo.env_runner_group.healthy, algo.env_runner_group.restarts = 2, 1
    assert health.check(algo, 4) == [
        "iteration 4: RLlib restarted 1 failed env runners; 2 of 2 sample, the "
        "run carries on"
    ]
    no_runners = type("Algo", (), {"env_runner_group": None})()
    assert cluster.RunnerHealth(no_runners).check(no_runners, 1) == []
