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
import weakref
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .reference import ReferenceTable
from .scenarios import Scenario
from .simulator import EpisodeSource
from .unicycle import FloatArray

Episode = tuple[Scenario, ReferenceTable, FloatArray]
"""What ``EpisodeSource.draw`` returns: scenario, table, ``(n, 3)`` start poses."""

DEPTH = 2
"""Episodes the worker keeps drawn ahead per formation."""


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
                self._sources,
                depth,
                self._slots.address,
                self._requests,
                self._episodes,
            ),
            name="formation-env-prefetch",
            daemon=True,
        )
        self._process.start()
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
            scenario, poses, table = pickle.loads(payload)
            if table is None:  # in the shared slot: copied out before "took"
                table = self._slots.read(formation, slot, rows)
                scenario._tables[self._sources[formation].dt] = table
            self._took(formation)
            rng.bit_generator.state = after
            self._expected[formation] = after
            self.prefetched += 1
            return scenario, table, poses
        drawn = self._sources[formation].draw(rng)
        after = rng.bit_generator.state
        if self._streaming[formation] and self._expected[formation] == state:
            self._expected[formation] = after  # the worker's stream goes on
        else:
            self._restart(formation, after)
        return drawn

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

    # ------------------------------------------------------------- helpers

    def _prefetched(
        self, formation: int, state: Mapping[str, Any]
    ) -> tuple[Any, ...] | None:
        """The ready episode drawn from ``state`` (without its ``before``), or None."""
        self._drain()
        ready = self._ready[formation]
        while ready and ready[0][0] != state:
            ready.popleft()  # from a state the generator has left
            self._took(formation)
        if ready:
            return ready.popleft()[1:]
        if self._alive and not self._process.is_alive():
            self.close()  # the worker is gone: draw in place from now on
        return None

    def _took(self, formation: int) -> None:
        """Tell the worker an episode of the current stream is used up."""
        if self._alive:
            self._requests.put(("took", formation, self._generation[formation]))

    def _drain(self) -> None:
        """Move the episodes the worker has sent into the ready queues."""
        try:
            while self._alive and not self._episodes.empty():
                self._file(self._episodes.get())
        except (EOFError, OSError, ValueError):  # a broken queue
            self.close()

    def _file(self, message: tuple[Any, ...]) -> None:
        kind, formation, generation = message[:3]
        if generation != self._generation[formation]:
            return  # a stream that was restarted since
        if kind == "episode":
            self._ready[formation].append(message[3:])
        else:  # "stopped": the draw failed there; drawing in place raises it
            self._streaming[formation] = False

    def _restart(self, formation: int, state: Mapping[str, Any]) -> None:
        """Start the worker drawing ``formation``'s episodes from ``state``."""
        self._generation[formation] += 1
        self._ready[formation].clear()
        self._expected[formation] = state
        self._streaming[formation] = self._alive
        if self._alive:
            self._requests.put(
                ("restart", formation, self._generation[formation], state)
            )


def _stop(requests: Any, episodes: Any, process: Any, slots: SlotStore) -> None:
    """Ask the worker to stop; end it if it does not; remove the slots' file."""
    try:
        requests.put(("stop", -1, -1))
    except Exception:  # pragma: no cover - the queue is already gone
        pass
    process.join(timeout=2.0)
    if process.is_alive():  # pragma: no cover - a stuck worker
        process.terminate()
        process.join(timeout=2.0)
    episodes.cancel_join_thread()
    episodes.close()
    slots.remove()


def _serve(
    sources: list[EpisodeSource],
    depth: int,
    address: tuple[str, tuple[int, int, int], int],
    requests: Any,
    episodes: Any,
) -> None:
    """The worker: draw ahead for every active stream, as requests say."""
    # The queue's feeder thread writes the episodes to the pipe as the caller
    # reads them; it must not wait 5 ms for the GIL behind a draw.
    sys.setswitchinterval(1e-4)
    slots = SlotStore.attach(address)
    count = len(sources)
    rngs: list[np.random.Generator | None] = [None] * count
    generation = [0] * count
    queued = [0] * count
    written = [0] * count  # episodes written per formation: the next slot
    turn = 0
    while True:
        wanting = [b for b in range(count) if rngs[b] is not None and queued[b] < depth]
        if not wanting or not requests.empty():
            kind, b, gen, *rest = requests.get()
            if kind == "stop":
                return
            if kind == "restart":
                fresh = np.random.default_rng()
                fresh.bit_generator.state = rest[0]
                rngs[b], generation[b], queued[b] = fresh, gen, 0
            elif kind == "took" and gen == generation[b]:
                queued[b] -= 1
            continue
        b = wanting[turn % len(wanting)]
        turn += 1
        stream = rngs[b]
        assert stream is not None
        before = stream.bit_generator.state
        try:
            scenario, table, poses = sources[b].draw(stream)
        except Exception:  # drawing in place will raise it for the caller
            rngs[b] = None
            episodes.put(("stopped", b, generation[b]))
            continue
        after = stream.bit_generator.state
        # At most `depth` episodes of a formation are untaken: slot
        # `written % depth` is free once the one before it was taken.
        slot = written[b] % depth
        key = sources[b].dt
        if slots.write(b, slot, table) and scenario._tables.get(key) is table:
            del scenario._tables[key]  # it travels in the slot, not the pickle
            payload = pickle.dumps((scenario, poses, None), pickle.HIGHEST_PROTOCOL)
            scenario._tables[key] = table
        else:
            payload = pickle.dumps((scenario, poses, table), pickle.HIGHEST_PROTOCOL)
        written[b] += 1
        rows = table.time.shape[0]
        episodes.put(("episode", b, generation[b], before, after, slot, rows, payload))
        queued[b] += 1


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
        """A new store sized for the sources' first episodes."""
        n = sources[0].n_robots if sources else 1
        rows = max((s.first.num_steps(s.dt) + 1 for s in sources), default=1)
        handle, path = tempfile.mkstemp(prefix="formation-env-episodes-")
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
