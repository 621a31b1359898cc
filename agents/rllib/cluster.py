"""Ray for a training run: the cluster it joins or the instance it starts, and its CPUs.

``start_ray`` connects to ``--address`` (``auto``, ``HOST:PORT`` or
``ray://HOST:PORT``) or starts a local instance, and turns Ray's failures to
connect (a 34-line traceback, or a wait with no end for an address nobody
answers at) into one ``ValueError`` line. ``check_runner_cpus`` refuses more
env runners than the cluster has CPUs for, before RLlib asks for them and
waits; ``PendingRunnersNotice`` says, while RLlib waits for CPUs that other
jobs hold, what it waits for; ``RunnerHealth`` turns the env runners that
RLlib's fault tolerance lost and restarted into lines of the run's log. Ray
is imported on use.
"""

from __future__ import annotations

import importlib.util
import socket
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any

RAY_CLIENT_HINT = (
    "ray:// addresses go through Ray Client, which needs grpcio: "
    'pip install "ray[client]"'
)
"""The refusal of a ``ray://`` address where Ray Client cannot run."""

CONNECT_SECONDS = 5.0
"""How long ``check_reachable`` waits for the cluster's port to answer."""


def split_address(address: str) -> tuple[str, str, int]:
    """``(scheme, host, port)`` of ``HOST:PORT`` or ``ray://HOST:PORT``.

    Raises:
        ValueError: not of either form.
    """
    scheme, _, rest = address.rpartition("://")
    host, _, port = rest.rpartition(":")
    if scheme not in ("", "ray") or not host or not port.isdigit():
        raise ValueError(
            f"--address {address!r}: give auto, HOST:PORT (the head's GCS port, "
            "6379 by default) or ray://HOST:PORT (Ray Client, 10001 by default)"
        )
    return scheme, host.strip("[]"), int(port)


def check_reachable(address: str, seconds: float = CONNECT_SECONDS) -> None:
    """Refuse an address whose port nobody answers at (Ray would wait on and on).

    Raises:
        ValueError: a malformed address, or nothing listens there.
    """
    _, host, port = split_address(address)
    try:
        with socket.create_connection((host, port), timeout=seconds):
            pass
    except OSError as error:
        reason = error.strerror or type(error).__name__
        raise ValueError(
            f"--address {address}: no Ray cluster answers there ({reason}); start "
            "one with `ray start --head`, or give no --address to run on a Ray "
            "instance of this command's own"
        ) from None


def check_ray_client() -> None:
    """Raise ``ImportError(RAY_CLIENT_HINT)`` where Ray Client cannot run."""
    if importlib.util.find_spec("grpc") is None:
        raise ImportError(RAY_CLIENT_HINT)


def start_ray(address: str | None, num_cpus: int | None) -> bool:
    """Connect to ``address`` or start a local Ray; True if this call started it.

    With ``address=None`` a new instance of ``num_cpus`` CPUs (None: all),
    never a cluster found through ``RAY_ADDRESS`` or the file a ``ray start``
    on this machine leaves behind; ``num_cpus`` is ignored with an address
    (``check_training_arguments`` refuses the pair).

    Raises:
        ValueError: an address that is malformed, that nothing answers at,
            or that Ray cannot join (no cluster found for ``auto``, a token
            that does not match).
        ImportError: a ``ray://`` address without Ray Client.
    """
    import ray

    if address and address.startswith("ray://"):
        check_ray_client()
    if address and address != "auto":
        check_reachable(address)
    if ray.is_initialized():
        return False
    if not address:
        ray.init(
            address="local",
            num_cpus=num_cpus,
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
        return True
    try:
        ray.init(address=address, log_to_driver=False, configure_logging=False)
    except (ConnectionError, RuntimeError) as error:
        first = str(error).strip().splitlines()[0] if str(error).strip() else ""
        raise ValueError(
            f"--address {address}: cannot join the Ray cluster: "
            f"{first or type(error).__name__}"
        ) from None
    return True


def cluster_cpus() -> tuple[float, float]:
    """``(free, total)`` CPUs of the Ray cluster this process is connected to."""
    import ray

    return (
        float(ray.available_resources().get("CPU", 0.0)),
        float(ray.cluster_resources().get("CPU", 0.0)),
    )


def check_runner_cpus(num_env_runners: int, cpus_per_runner: float) -> None:
    """Refuse more env runners than the whole cluster has CPUs for.

    RLlib would otherwise wait, silently and for ever, for CPUs that no node
    has. Runners that fit the cluster but not its free CPUs (other jobs hold
    them) are left to wait: ``PendingRunnersNotice`` says so.

    Raises:
        ValueError: ``num_env_runners * cpus_per_runner`` exceeds the CPUs of
            every node together.
    """
    needed = num_env_runners * cpus_per_runner
    if needed == 0:
        return
    free, total = cluster_cpus()
    if needed > total:
        raise ValueError(
            f"--num-env-runners {num_env_runners} needs {needed:g} CPUs "
            f"({cpus_per_runner:g} per env runner) and the Ray cluster has "
            f"{total:g} in all ({free:g} free): ask for at most "
            f"{int(total // cpus_per_runner)}, or add nodes "
            "(`ray start --address=HEAD:PORT` on each)"
        )


def pending_message(
    num_env_runners: int, needed: float, free: float, total: float
) -> str:
    """The line ``PendingRunnersNotice`` prints when the runners must wait for CPUs."""
    return (
        f"waiting for CPUs: {num_env_runners} env runners need {needed:g} and the "
        f"Ray cluster has {free:g} of {total:g} free (other jobs hold the rest; "
        "`ray status` shows them); Ctrl-C stops"
    )


class PendingRunnersNotice:
    """Around RLlib's build of its env runners: say so if they must wait for CPUs.

    A context manager. On entry, before any runner exists, it compares the
    cluster's free CPUs with what the runners need; if they are short (other
    jobs hold them), it prints ``pending_message`` through ``log`` at once,
    then a line every ``period`` seconds until it exits (the build done).
    """

    def __init__(
        self,
        num_env_runners: int,
        cpus_per_runner: float,
        log: Callable[[str], None],
        period: float = 10.0,
        cpus: Callable[[], tuple[float, float]] = cluster_cpus,
    ) -> None:
        self.num_env_runners = num_env_runners
        self.needed = num_env_runners * cpus_per_runner
        self.log, self.period, self.cpus = log, period, cpus
        self._done = threading.Event()
        self._thread: threading.Thread | None = None

    def _watch(self, start: float) -> None:
        while not self._done.wait(self.period):
            self.log(
                f"still waiting for CPUs for {self.num_env_runners} env runners "
                f"({time.monotonic() - start:.0f} s); Ctrl-C stops"
            )

    def __enter__(self) -> PendingRunnersNotice:
        if self.needed <= 0:
            return self
        free, total = self.cpus()
        if free < self.needed:
            self.log(pending_message(self.num_env_runners, self.needed, free, total))
            self._thread = threading.Thread(
                target=self._watch, args=(time.monotonic(),), daemon=True
            )
            self._thread.start()
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self._done.set()
        if self._thread is not None:
            self._thread.join(timeout=self.period + 5)


class RunnerHealth:
    """The env runners lost and restarted since the last look, as lines of the log.

    RLlib's fault tolerance (its defaults: ``restart_failed_env_runners``)
    takes an env runner that died (its node lost, its process killed) out of
    service, samples with the others, and restarts it; Ray logs the death as
    error dumps that say nothing of the run. ``check(algo, iteration)`` after
    each iteration returns the lines that do: how many were lost, how many
    came back, and that the run carries on.
    """

    def __init__(self, algo: Any) -> None:
        self.healthy, self.total, self.restarts = self.counts(algo)

    @staticmethod
    def counts(algo: Any) -> tuple[int, int, int]:
        """``(healthy, total, restarted so far)`` remote env runners of ``algo``."""
        group = getattr(algo, "env_runner_group", None)
        if group is None:
            return 0, 0, 0
        return (
            int(group.num_healthy_remote_workers()),
            int(group.num_remote_workers()),
            int(group.num_remote_worker_restarts()),
        )

    def check(self, algo: Any, iteration: int) -> list[str]:
        """The lines for what changed since the last call (none: nothing did)."""
        healthy, total, restarts = self.counts(algo)
        lines = []
        if healthy < self.healthy:
            lines.append(
                f"iteration {iteration}: {self.healthy - healthy} of {total} env "
                "runners failed (Ray's error lines above); the run carries on "
                f"with {healthy} while RLlib restarts them"
            )
        if restarts > self.restarts:
            lines.append(
                f"iteration {iteration}: RLlib restarted {restarts - self.restarts} "
                f"failed env runners; {healthy} of {total} sample, the run carries on"
            )
        self.healthy, self.total, self.restarts = healthy, total, restarts
        return lines
