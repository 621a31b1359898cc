"""Episode draws done ahead of time in a worker process, exactly as in place.

Drawing an episode of a randomized scenario (its path, shapes, graph,
reference table checked against (22), start poses) takes about a
millisecond; a batch of formations that all end together draws them all in
one step. ``EpisodePrefetcher`` moves that work to a worker process, which
draws each formation's next episodes while the caller steps (on a 2-core
machine, the core that the learner leaves free).

A draw depends only on the generator's state, so the worker reproduces it
exactly: for each formation it starts from the state of the caller's
generator after the last draw, draws ahead, and sends every episode with
the generator states before and after it. ``take(b, rng)`` uses a prefetched
episode only when ``rng`` is in the state that episode was drawn from, and
then moves ``rng`` to the state after it. Otherwise (the first episode, a
new seed, anything else that drew from ``rng`` in between) it draws in
place, as without prefetching, and restarts the worker's stream from there.
So the episodes, and the generator, are bit for bit those of drawing in
place, whatever the caller does with its generators.

The worker is started with ``multiprocessing``'s ``spawn`` method (safe
beside torch's threads): as with stable-baselines3's ``SubprocVecEnv``, a
script that makes one needs the ``if __name__ == "__main__":`` guard.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import sys
import tempfile
import time
import warnings
import weakref
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..scenarios.reference import ReferenceTable
from .episodes import Episode, EpisodeSource


class PrefetchError(ValueError):
    """Prefetching cannot give the episodes drawn in place (noise is on)."""


DEPTH = 2
"""Episodes the worker keeps drawn ahead per formation."""

STOP_SECONDS = 2.0
"""How long ``close`` waits for the worker to end before terminating it."""


class EpisodePrefetcher:
    """Draws the next episodes of ``len(sources)`` formations in a worker process.

    Args:
        sources: Each formation's episode source (randomized ones are worth it).
        depth: Episodes kept drawn ahead per formation.
        context: The ``multiprocessing`` start method (``"spawn"`` is safe
            beside torch's threads).
    """

    def __init__(
        self,
        sources: Sequence[EpisodeSource],
        depth: int = DEPTH,
        context: str = "spawn",
    ) -> None:
        if not (isinstance(depth, int) and depth > 0):
            raise ValueError(f"depth must be a positive integer, got {depth!r}")
        self._sources = list(sources)
        self._slots = SlotStore.create(self._sources, depth)
        ctx: Any = multiprocessing.get_context(context)
        self._requests = ctx.SimpleQueue()
        self._episodes = ctx.Queue()
        self._process = ctx.Process(
            target=_serve,
            args=(
                describe_sources(self._sources),
                depth,
                self._slots.address,
                self._requests,
                self._episodes,
            ),
            name="formation-env-prefetch",
            daemon=True,
        )
        try:
            self._process.start()
        except BaseException:
            self._slots.remove()
            raise
        # Only the worker writes episodes: without this process's copy of the
        # pipe's write end, a read from a worker that died mid-message ends
        # (EOFError) instead of waiting for the rest.
        writer = getattr(self._episodes, "_writer", None)
        if writer is not None:
            writer.close()
        self._generation = [0] * len(self._sources)
        # Per formation: (state before, state after, slot, rows, payload).
        self._ready: list[deque[tuple[Any, ...]]] = [deque() for _ in self._sources]
        self._streaming = [False] * len(self._sources)
        # The state the stream's next episode is drawn from.
        self._expected: list[Mapping[str, Any] | None] = [None] * len(self._sources)
        self._alive = True
        self.prefetched = 0
        """Episodes taken from the worker (the rest were drawn in place)."""
        self._finalizer = weakref.finalize(
            self, _stop, self._requests, self._episodes, self._process, self._slots
        )

    def take(self, formation: int, rng: np.random.Generator) -> Episode:
        """Formation ``formation``'s next episode from ``rng``, as ``draw(rng)``.

        Never waits: if the worker has not sent the episode yet, it is drawn
        here (and the worker's copy dropped when it comes).
        """
        state = rng.bit_generator.state
        ready = self._prefetched(formation, state)
        if ready is not None:
            after, slot, rows, payload = ready
            scenario, poses, table, drawn = pickle.loads(payload)
            if slot >= 0:  # in the shared slot: copied out before "took"
                table = self._slots.read(formation, slot, rows)
                scenario._tables[self._sources[formation].dt] = table
            elif table is None:  # too long for a slot: in a file of its own
                table = _read_overflow(rows)
                scenario._tables[self._sources[formation].dt] = table
            self._took(formation)
            rng.bit_generator.state = after
            self._expected[formation] = after
            self.prefetched += 1
            return Episode(scenario, table, poses, drawn)
        episode = self._sources[formation].draw(rng)
        after = rng.bit_generator.state
        if self._streaming[formation] and _same_state(self._expected[formation], state):
            self._expected[formation] = after  # the worker's stream goes on
        else:
            self._restart(formation, after)
        return episode

    def collect(self) -> None:
        """Receive the episodes the worker has sent so far, without waiting.

        Calling it between draws (``BatchedFormationEnv.step`` does, every
        ``COLLECT_EVERY`` steps) keeps the pipe from filling, so that a
        ``take`` finds its episode here.
        """
        self._drain()

    def pending(self, formation: int) -> int:
        """Episodes of ``formation``'s stream received and not yet taken."""
        return len(self._ready[formation])

    def streaming(self, formation: int) -> bool:
        """Whether the worker is drawing ``formation``'s next episodes."""
        return self._alive and self._streaming[formation]

    def close(self) -> None:
        """Stop the worker (also done when the prefetcher is collected)."""
        self._alive = False
        self._finalizer()
        for ready in self._ready:
            for entry in ready:
                _drop(entry)
            ready.clear()

    # ------------------------------------------------------------- helpers

    def _prefetched(
        self, formation: int, state: Mapping[str, Any]
    ) -> tuple[Any, ...] | None:
        """The ready episode drawn from ``state`` (without its ``before``), or None."""
        self._drain()
        ready = self._ready[formation]
        while ready and not _same_state(ready[0][0], state):
            _drop(ready.popleft())  # from a state the generator has left
            self._took(formation)
        if ready:
            return ready.popleft()[1:]
        if self._alive and not self._process.is_alive():
            self._worker_ended()
        return None

    def _worker_ended(self) -> None:
        """The worker is gone: say so once, and draw in place from now on."""
        self._process.join(timeout=STOP_SECONDS)
        code = self._process.exitcode
        if code not in (0, None) and self.prefetched == 0:
            warnings.warn(
                f"the prefetch worker ended with exit code {code} before sending an "
                "episode (see its error above): episodes are drawn in place (the "
                "same ones, slower). A script that makes an env with prefetch=True "
                'needs the `if __name__ == "__main__":` guard (multiprocessing\'s '
                "spawn start method); or pass prefetch=False",
                RuntimeWarning,
                stacklevel=4,
            )
        self.close()

    def _took(self, formation: int) -> None:
        """Tell the worker an episode of the current stream is used up."""
        if self._alive:
            self._requests.put(("took", formation, self._generation[formation]))

    def _drain(self) -> None:
        """Move the episodes the worker has sent into the ready queues."""
        try:
            while self._alive and not self._episodes.empty():
                self._file(self._episodes.get())
        except (EOFError, OSError, ValueError):  # a broken queue: the worker died
            self._worker_ended()

    def _file(self, message: tuple[Any, ...]) -> None:
        kind, formation, generation = message[:3]
        if kind == "attached":  # both processes have it mapped: unlink it now
            self._slots.remove()
            return
        if generation != self._generation[formation]:
            if kind == "episode":
                _drop(message[3:])
            return  # a stream that was restarted since
        if kind == "episode":
            self._ready[formation].append(message[3:])
        else:  # "stopped": the draw failed there; drawing in place raises it
            self._streaming[formation] = False

    def _restart(self, formation: int, state: Mapping[str, Any]) -> None:
        """Start the worker drawing ``formation``'s episodes from ``state``."""
        self._generation[formation] += 1
        for entry in self._ready[formation]:
            _drop(entry)
        self._ready[formation].clear()
        self._expected[formation] = state
        self._streaming[formation] = self._alive
        if self._alive:
            self._requests.put(
                ("restart", formation, self._generation[formation], state)
            )


def _stop(requests: Any, episodes: Any, process: Any, slots: SlotStore) -> None:
    """Ask the worker to stop; end it if it does not; remove the slots' file.

    The episodes still in the pipe are read and dropped meanwhile, so that a
    worker blocked on a full pipe can finish.
    """
    try:
        requests.put(("stop", -1, -1))
    except Exception:  # pragma: no cover - the queue is already gone
        pass
    deadline = time.monotonic() + STOP_SECONDS
    while process.is_alive() and time.monotonic() < deadline:
        try:
            while not episodes.empty():
                message = episodes.get(timeout=0.05)
                if message[0] == "episode":
                    _drop(message[3:])
        except Exception:  # empty, or a broken pipe: the worker is ending
            pass
        process.join(timeout=0.01)
    if process.is_alive():  # a stuck worker
        process.terminate()
        process.join(timeout=STOP_SECONDS)
    if process.is_alive():  # a stopped one (SIGSTOP) does not take SIGTERM
        process.kill()
        process.join(timeout=STOP_SECONDS)
    episodes.cancel_join_thread()
    episodes.close()
    requests.close()
    slots.remove()


def describe_sources(sources: Sequence[EpisodeSource]) -> tuple[list[Any], list[int]]:
    """What the worker needs to rebuild the sources: a few hundred bytes.

    The distinct sources' ``(scenario, options, dt, limits)`` and each
    formation's index among them, not the sources themselves (their tables
    would be a payload larger than a pipe's buffer, which blocks ``start``
    if the worker fails before reading it).
    """
    distinct: dict[int, int] = {}
    described: list[Any] = []
    index = []
    for source in sources:
        if id(source) not in distinct:
            distinct[id(source)] = len(described)
            described.append((source.name, source.options, source.dt, source.limits))
        index.append(distinct[id(source)])
    return described, index


def _rebuild_sources(description: tuple[list[Any], list[int]]) -> list[EpisodeSource]:
    described, index = description
    built = [EpisodeSource(*args) for args in described]
    return [built[i] for i in index]


def _serve(
    description: tuple[list[Any], list[int]],
    depth: int,
    address: tuple[str, tuple[int, int, int], int],
    requests: Any,
    episodes: Any,
) -> None:
    """The worker: draw ahead for every active stream, as requests say.

    It ends when its parent does (however the parent ends: it watches the
    parent's sentinel), and does not hold the parent's output streams.
    """
    # The queue's feeder thread writes the episodes to the pipe as the caller
    # reads them; it must not wait 5 ms for the GIL behind a draw.
    sys.setswitchinterval(1e-4)
    sources = _rebuild_sources(description)
    _release_output_streams()
    parent = multiprocessing.parent_process()
    watch = [] if parent is None else [parent.sentinel]
    reader = getattr(requests, "_reader", None)
    slots = SlotStore.attach(address)
    slots.remove()  # both processes have it mapped: no file outlives them
    episodes.put(("attached", -1, -1))
    count = len(sources)
    rngs: list[np.random.Generator | None] = [None] * count
    generation = [0] * count
    queued = [0] * count
    written = [0] * count  # episodes written per formation: the next slot
    turn = 0
    while True:
        wanting = [b for b in range(count) if rngs[b] is not None and queued[b] < depth]
        if watch and _parent_gone(watch, reader, idle=not wanting):
            episodes.cancel_join_thread()
            return
        if not wanting or not requests.empty():
            kind, b, gen, *rest = requests.get()
            if kind == "stop":
                episodes.cancel_join_thread()  # what is unread is dropped
                return
            if kind == "restart":
                generation[b], queued[b] = gen, 0
                try:  # the caller's kind of bit generator, in its state
                    state = rest[0]
                    bits = getattr(np.random, state["bit_generator"])()
                    bits.state = state
                    rngs[b] = np.random.Generator(bits)
                except Exception:  # not one numpy can rebuild: draw in place
                    rngs[b] = None
                    episodes.put(("stopped", b, gen))
            elif kind == "took" and gen == generation[b]:
                queued[b] -= 1
            continue
        b = wanting[turn % len(wanting)]
        turn += 1
        stream = rngs[b]
        assert stream is not None
        before = stream.bit_generator.state
        try:
            scenario, table, poses, drawn = sources[b].draw(stream)
        except Exception:  # drawing in place will raise it for the caller
            rngs[b] = None
            episodes.put(("stopped", b, generation[b]))
            continue
        after = stream.bit_generator.state
        # At most `depth` episodes of a formation are untaken: slot
        # `written % depth` is free once the one before it was taken.
        slot = written[b] % depth
        key = sources[b].dt
        rows: Any = table.time.shape[0]
        cached = scenario._tables.get(key) is table
        if cached:  # the table travels beside the pickle, not in it
            del scenario._tables[key]
        if not slots.write(b, slot, table):  # too long for a slot
            slot, rows = -1, _write_overflow(table) if cached else None
        inline = None if cached else table
        payload = pickle.dumps(
            (scenario, poses, inline, drawn), pickle.HIGHEST_PROTOCOL
        )
        if cached:
            scenario._tables[key] = table
        written[b] += 1
        episodes.put(("episode", b, generation[b], before, after, slot, rows, payload))
        queued[b] += 1


def _release_output_streams() -> None:
    """Point the worker's stdout and stderr at ``/dev/null``.

    A pipe the parent writes to (``formation train | cat``) then ends with
    the parent, not with the worker.
    """
    try:
        null = os.open(os.devnull, os.O_WRONLY)
    except OSError:  # pragma: no cover - no /dev/null
        return
    for fd in (1, 2):
        try:
            os.dup2(null, fd)
        except OSError:  # pragma: no cover - a closed stream
            pass
    os.close(null)


def _parent_gone(watch: list[Any], reader: Any, idle: bool) -> bool:
    """Whether the parent has ended; when ``idle``, wait for a request or that end."""
    from multiprocessing.connection import wait

    if idle and reader is not None:
        while True:
            ready = wait([reader, *watch])
            if any(w in ready for w in watch):
                return True
            if reader in ready:
                return False
    return bool(wait(watch, timeout=0))


def _write_overflow(table: ReferenceTable) -> str:
    """A table too long for a slot, in a temporary file of its own; its path."""
    parent = multiprocessing.parent_process()
    owner = parent.pid if parent is not None else os.getpid()
    handle, path = tempfile.mkstemp(prefix=f"{TABLE_PREFIX}{owner}-")
    with os.fdopen(handle, "wb") as file:
        pickle.dump(table, file, pickle.HIGHEST_PROTOCOL)
    return path


def _read_overflow(path: str) -> ReferenceTable:
    """The table of ``_write_overflow``; the file is removed."""
    with open(path, "rb") as file:
        table: ReferenceTable = pickle.load(file)
    _discard_overflow(path)
    for array in table:
        array.setflags(write=False)
    return table


SLOTS_PREFIX = "formation-env-episodes-"
TABLE_PREFIX = "formation-env-table-"
"""The prefixes of the prefetcher's temporary files, followed by the owner's pid."""


def remove_orphaned_files() -> list[str]:
    """Remove the prefetchers' temporary files whose owning process has ended.

    A process killed between making its shared file and the worker's mapping
    of it (or with overflow tables unread) leaves them; the next prefetcher
    removes them.
    """
    removed: list[str] = []
    folder = tempfile.gettempdir()
    try:
        names = os.listdir(folder)
    except OSError:  # pragma: no cover - an unreadable temporary directory
        return removed
    for name in names:
        prefix = next(
            (p for p in (SLOTS_PREFIX, TABLE_PREFIX) if name.startswith(p)), None
        )
        if prefix is None:
            continue
        pid = name[len(prefix) :].split("-", 1)[0]
        if not pid.isdigit() or _alive(int(pid)):
            continue
        path = os.path.join(folder, name)
        _discard_overflow(path)
        removed.append(path)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process: alive
        return True
    return True


def _same_state(a: Any, b: Any) -> bool:
    """Whether two ``bit_generator.state`` values are equal (arrays compared too)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same_state(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(a, b))
    return bool(a == b)


def _drop(entry: tuple[Any, ...]) -> None:
    """Forget a received episode ``(before, after, slot, rows, payload)``."""
    _, _, slot, rows, _ = entry
    if slot < 0 and isinstance(rows, str):
        _discard_overflow(rows)


def _discard_overflow(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


class SlotStore:
    """Reference tables passed through a memory-mapped file, ``depth`` per formation.

    A slot holds a table's arrays back to back, ``rows (1 + 10 n)`` floats
    for ``rows`` time steps; a table longer than the slots hold travels in
    the message instead.
    """

    def __init__(self, path: str, shape: tuple[int, int, int], n: int, mode: Any):
        self.path, self.shape, self.n_robots = path, shape, n
        self.array = np.memmap(path, dtype=np.float64, mode=mode, shape=shape)

    @classmethod
    def create(cls, sources: Sequence[EpisodeSource], depth: int) -> SlotStore:
        """A new store sized for the first episodes of the randomized sources."""
        n = sources[0].n_robots if sources else 1
        drawn = [s for s in sources if s.randomized] or list(sources)
        rows = max((s.first.num_steps(s.dt) + 1 for s in drawn), default=1)
        remove_orphaned_files()
        handle, path = tempfile.mkstemp(prefix=f"{SLOTS_PREFIX}{os.getpid()}-")
        os.close(handle)
        return cls(path, (max(len(sources), 1), depth, rows * (1 + 10 * n)), n, "w+")

    @property
    def address(self) -> tuple[str, tuple[int, int, int], int]:
        """What ``attach`` needs: the file, the shape, the number of robots."""
        return self.path, self.shape, self.n_robots

    @classmethod
    def attach(cls, address: tuple[str, tuple[int, int, int], int]) -> SlotStore:
        """The store made by ``create``, opened in another process."""
        path, shape, n = address
        return cls(path, shape, n, "r+")

    def write(self, formation: int, slot: int, table: ReferenceTable) -> bool:
        """Put ``table`` into the slot; False (nothing written) if it does not fit."""
        flat = self.array[formation, slot]
        if sum(a.size for a in table) > flat.size:
            return False
        start = 0
        for array in table:
            flat[start : start + array.size] = array.ravel()
            start += array.size
        return True

    def read(self, formation: int, slot: int, rows: int) -> ReferenceTable:
        """A copy of the table of ``rows`` time steps in the slot (read-only)."""
        flat = self.array[formation, slot]
        n = self.n_robots
        arrays = []
        start = 0
        for shape in [(rows,), (rows, n, 3)] + [(rows, n)] * 7:
            size = int(np.prod(shape))
            array = np.array(flat[start : start + size]).reshape(shape)
            array.setflags(write=False)
            arrays.append(array)
            start += size
        return ReferenceTable(*arrays)

    def remove(self) -> None:
        """Delete the file."""
        try:
            os.unlink(self.path)
        except OSError:
            pass
