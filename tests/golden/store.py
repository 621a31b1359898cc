"""Golden episodes, stored so that they compare across machines.

A recorded episode is a set of *streams*: one array per published field per
step (observations, rewards, every info entry, ...). Bit-for-bit equality of
floating-point streams is a claim for one machine and one set of library
versions only: BLAS kernels, numpy's SIMD transcendental functions, numba's
code generation for the host CPU and torch's matmul kernels all move the
last bits. So the stored form of a case is:

- **exact fields** (booleans, integers, strings: agent names, info keys,
  flags, episode counts): a sha256 per chunk of steps, compared exactly;
- **float fields**: the layout (per-step shapes and the non-finite entries)
  exactly, and the values with a tolerance ``|now - recorded| <= atol +
  rtol * |recorded|`` per element, checked through
  - a *fingerprint* per chunk of ``CHUNK`` steps: ``S = sum(w * x)`` with
    fixed weights ``w`` in ``[1, 2)``, and ``A = sum(w * |x|)``. If every
    element is within its tolerance then ``|S_now - S_rec| <= atol * sum(w)
    + rtol * A_rec``, so this check never fails where the element-wise one
    passes; a change shows once its weighted size exceeds the chunk's summed
    tolerance (for a cost of 1e-2, one step's change of ~5e-7);
  - *snapshots*: every element at every ``SNAPSHOT``-th step, compared one
    by one, so that a failure names the step, the index and both values.
    Since the state carries every change forward, a change of the dynamics
    at any step also reaches the next snapshot.

Angles (headings, bearings, the orientation error) are wrapped to
``[-pi, pi)``, so a value next to ``pi`` on one machine can be next to
``-pi`` on another (measured: a bearing of the desired formation flips by
``2 pi`` under OpenBLAS's Prescott kernels). Their columns (``ANGLES``) are
compared modulo ``2 pi`` with the tolerance ``atol + rtol * pi``, and enter
the fingerprint as their sine and cosine.

Sums are exact (``math.fsum``), so the fingerprints themselves do not
depend on the machine's summation order.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

CHUNK = 16
"""Steps per fingerprint (and per exact digest)."""

SNAPSHOT = 64
"""Every ``SNAPSHOT``-th step is stored whole (steps 0, 64, 128, ...)."""

FORMAT = 2
"""The stored form's version (1 was sha256 digests, bit for bit)."""


ANGLES: dict[str, tuple[int, ...]] = {
    "observation": (2,),
    "final_observation": (2,),
    "info.desired_pose": (2,),
    "info.reference_pose": (2,),
    "info.formation": (1, 2),
    "info.formation_desired": (1, 2),
}
"""Each field's angle columns (indices on the last axis)."""


@dataclass(frozen=True)
class Tolerance:
    """Element-wise tolerance ``|now - recorded| <= atol + rtol * |recorded|``."""

    atol: float
    rtol: float

    def bound(
        self, recorded: np.ndarray, angle: np.ndarray | bool = False
    ) -> np.ndarray:
        """The allowed difference for each recorded element (angles: ``|x| = pi``)."""
        return self.atol + self.rtol * np.where(angle, np.pi, np.abs(recorded))


def weights(count: int) -> np.ndarray:
    """The fixed fingerprint weights ``1 + frac(k * golden ratio)``, ``k < count``.

    Exact IEEE operations only (a product and a floor), so the same on every
    machine.
    """
    k = np.arange(count, dtype=np.float64)
    phase = k * 0.6180339887498949
    return 1.0 + (phase - np.floor(phase))


def is_float(array: np.ndarray) -> bool:
    """Whether a stream is compared with a tolerance (a float dtype)."""
    return array.dtype.kind == "f"


def _canonical(array: np.ndarray) -> np.ndarray:
    """An exact field in a machine-independent dtype (int64, bool, unicode)."""
    if array.dtype.kind in "iu":
        return array.astype(np.int64)
    if array.dtype.kind == "b":
        return array.astype(bool)
    if array.dtype.kind in "US":
        return array.astype(str)
    return array


def _exact_digest(arrays: list[np.ndarray]) -> str:
    """sha256 (16 hex digits) of a chunk of exact arrays, shapes included."""
    digest = hashlib.sha256()
    for array in arrays:
        value = np.ascontiguousarray(_canonical(array))
        if value.dtype.kind == "U":
            data = "\x1f".join(value.reshape(-1).tolist()).encode()
        else:
            data = value.tobytes()
        digest.update(f"{value.dtype.kind}{value.shape}".encode())
        digest.update(data)
    return digest.hexdigest()[:16]


def _layout_digest(arrays: list[np.ndarray]) -> str:
    """sha256 of a chunk of float arrays' shapes and non-finite entries."""
    digest = hashlib.sha256()
    for array in arrays:
        flat = np.asarray(array, dtype=np.float64).reshape(-1)
        bad = np.flatnonzero(~np.isfinite(flat))
        digest.update(f"{array.shape}".encode())
        digest.update(bad.astype(np.int64).tobytes())
        digest.update(np.array([repr(float(v)) for v in flat[bad]]).tobytes())
    return digest.hexdigest()[:16]


def angle_mask(name: str, array: np.ndarray) -> np.ndarray:
    """Which elements of ``array`` (flattened) are angles of field ``name``."""
    mask = np.zeros(np.shape(array), dtype=bool)
    columns = ANGLES.get(name, ())
    if columns and mask.ndim and mask.shape[-1] > max(columns):
        mask[..., list(columns)] = True
    return mask.reshape(-1)


def _flat(name: str, arrays: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """A chunk's values as float64, non-finite entries as 0, and its angle mask."""
    if not arrays:
        return np.zeros(0), np.zeros(0, dtype=bool)
    flat = np.concatenate([np.asarray(a, dtype=np.float64).reshape(-1) for a in arrays])
    mask = np.concatenate([angle_mask(name, a) for a in arrays])
    return np.where(np.isfinite(flat), flat, 0.0), mask


def fingerprint(
    name: str, arrays: list[np.ndarray]
) -> tuple[float, float, float, float]:
    """A chunk's ``(sum(w), sum(w * x), sum(w * |x|), sum(w_angle))``, summed exactly.

    The plain elements enter as they are; each angle as its sine and its
    cosine (two weights each, counted in the last sum, not the first).
    """
    flat, mask = _flat(name, arrays)
    plain = flat[~mask]
    angles = flat[mask]
    values = np.concatenate([plain, np.sin(angles), np.cos(angles)])
    w = weights(values.size)
    return (
        math.fsum(w[: plain.size].tolist()),
        math.fsum((w * values).tolist()),
        math.fsum((w[: plain.size] * np.abs(plain)).tolist()),
        math.fsum(w[plain.size :].tolist()),
    )


@dataclass
class Stream:
    """One field of one case: the step of each array and the arrays."""

    steps: list[int]
    arrays: list[np.ndarray]

    def chunks(self) -> list[list[np.ndarray]]:
        """The arrays grouped by chunk of steps (by step index // CHUNK)."""
        out: dict[int, list[np.ndarray]] = {}
        for step, array in zip(self.steps, self.arrays, strict=True):
            out.setdefault(step // CHUNK, []).append(array)
        return [out[k] for k in sorted(out)]

    def chunk_starts(self) -> list[int]:
        """The first step of each chunk that has arrays."""
        return sorted({step // CHUNK * CHUNK for step in self.steps})


def summarize(
    streams: dict[str, Stream],
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The stored form of one case: JSON metadata and numeric arrays.

    Returns:
        ``(meta, arrays)``: ``meta[field]`` has the kind (``exact`` or
        ``float``), the chunk starts and the exact or layout digests;
        ``arrays`` has ``FIELD/fingerprint`` (chunks x 4) and
        ``FIELD/snapshot`` (the snapshot steps' values, concatenated) with
        ``FIELD/snapshot_index`` (step and length of each snapshot).
    """
    meta: dict[str, Any] = {}
    arrays: dict[str, np.ndarray] = {}
    for name, stream in sorted(streams.items()):
        chunks = stream.chunks()
        if not is_float(stream.arrays[0]):
            meta[name] = {
                "kind": "exact",
                "chunk_starts": stream.chunk_starts(),
                "digests": [_exact_digest(c) for c in chunks],
            }
            continue
        meta[name] = {
            "kind": "float",
            "chunk_starts": stream.chunk_starts(),
            "layout": [_layout_digest(c) for c in chunks],
        }
        arrays[f"{name}/fingerprint"] = np.array(
            [fingerprint(name, c) for c in chunks], dtype=np.float64
        ).reshape(-1, 4)
        snaps = [
            (step, np.asarray(a, dtype=np.float64).reshape(-1), angle_mask(name, a))
            for step, a in zip(stream.steps, stream.arrays, strict=True)
            if step % SNAPSHOT == 0
        ]
        arrays[f"{name}/snapshot"] = np.concatenate(
            [np.zeros(0)] + [v for _, v, _ in snaps]
        )
        arrays[f"{name}/snapshot_angle"] = np.concatenate(
            [np.zeros(0, dtype=bool)] + [m for _, _, m in snaps]
        )
        arrays[f"{name}/snapshot_index"] = np.array(
            [(step, v.size) for step, v, _ in snaps], dtype=np.int64
        ).reshape(-1, 2)
    return meta, arrays


@dataclass(frozen=True)
class Recorded:
    """One case as stored: its metadata, arrays and sums."""

    steps: int
    sums: dict[str, float]
    meta: dict[str, Any]
    arrays: dict[str, np.ndarray]


def compare(
    case: str,
    streams: dict[str, Stream],
    sums: dict[str, float],
    steps: int,
    recorded: Recorded,
    tolerance_of: Any,
) -> list[str]:
    """What differs between a run and its recording, one line per finding.

    Args:
        case: The case's name (for the messages).
        streams: The run's streams.
        sums: The run's sums (``J``).
        steps: The run's step count.
        recorded: The recording.
        tolerance_of: ``field -> Tolerance`` for the float fields.

    Returns:
        The mismatches (empty when the run matches): each names the case,
        the field, the step (or steps), both values and the tolerance.
    """
    problems: list[str] = []
    if steps != recorded.steps:
        problems.append(f"{case}: {steps} steps, recorded {recorded.steps}")
    if sorted(streams) != sorted(recorded.meta):
        problems.append(
            f"{case}: fields {sorted(streams)}, recorded {sorted(recorded.meta)}"
        )
        return problems
    now_meta, now_arrays = summarize(streams)
    for name in sorted(recorded.meta):
        problems += _compare_field(
            case, name, now_meta[name], now_arrays, recorded, tolerance_of(name)
        )
    for key, value in recorded.sums.items():
        tol = tolerance_of("reward")
        got = sums.get(key, math.nan)
        allowed = steps * tol.atol + tol.rtol * abs(value)
        if not abs(got - value) <= allowed:
            problems.append(
                f"{case}: sum {key} = {got!r}, recorded {value!r} (differs by "
                f"{abs(got - value):.3g} > tolerance {allowed:.3g})"
            )
    return problems


def _compare_field(
    case: str,
    name: str,
    now: dict[str, Any],
    arrays: dict[str, np.ndarray],
    recorded: Recorded,
    tol: Tolerance,
) -> list[str]:
    """The mismatches of one field (see ``compare``)."""
    rec = recorded.meta[name]
    if now["kind"] != rec["kind"] or now["chunk_starts"] != rec["chunk_starts"]:
        return [f"{case}: {name} changed kind or steps ({now['kind']}, {rec['kind']})"]
    key = "digests" if rec["kind"] == "exact" else "layout"
    for start, a, b in zip(rec["chunk_starts"], now[key], rec[key], strict=True):
        if a != b:
            what = "values" if key == "digests" else "shapes or non-finite entries"
            return [
                f"{case}: {name} {what} differ exactly at steps {start}-"
                f"{start + CHUNK - 1} (compared exactly: not a float tolerance)"
            ]
    if rec["kind"] == "exact":
        return []
    problems: list[str] = []
    fp_now = arrays[f"{name}/fingerprint"]
    fp_rec = recorded.arrays[f"{name}/fingerprint"]
    for start, (w, s, _, wa), (w_rec, s_rec, a_rec, wa_rec) in zip(
        rec["chunk_starts"], fp_now, fp_rec, strict=True
    ):
        allowed = tol.atol * w_rec + tol.rtol * a_rec
        allowed += (tol.atol + tol.rtol * np.pi) * wa_rec
        allowed += 1e-12 * (abs(s_rec) + allowed)  # rounding of the products
        if (w, wa) != (w_rec, wa_rec) or not abs(s - s_rec) <= allowed:
            problems.append(
                f"{case}: {name} at steps {start}-{start + CHUNK - 1}: weighted "
                f"sum {float(s)!r}, recorded {float(s_rec)!r}, differs by "
                f"{abs(s - s_rec):.3g} > "
                f"{allowed:.3g} (atol {tol.atol:g}, rtol {tol.rtol:g} per element)"
            )
            break
    problems += _compare_snapshots(case, name, arrays, recorded, tol)
    return problems


def _compare_snapshots(
    case: str,
    name: str,
    arrays: dict[str, np.ndarray],
    recorded: Recorded,
    tol: Tolerance,
) -> list[str]:
    """The first snapshot element of a field out of its tolerance, if any."""
    index = recorded.arrays[f"{name}/snapshot_index"]
    values_now = arrays[f"{name}/snapshot"]
    values_rec = recorded.arrays[f"{name}/snapshot"]
    if values_now.shape != values_rec.shape:
        return [f"{case}: {name} snapshot sizes differ"]
    angle = recorded.arrays[f"{name}/snapshot_angle"].astype(bool)
    finite = np.isfinite(values_rec)
    diff = np.where(finite, np.abs(values_now - values_rec), 0.0)
    diff = np.where(angle, np.abs((diff + np.pi) % (2 * np.pi) - np.pi), diff)
    bound = tol.bound(np.where(finite, values_rec, 0.0), angle)
    bad = np.flatnonzero(~(diff <= bound))
    if not bad.size:
        return []
    first = int(bad[0])
    offset = 0
    for step, size in index:
        if first < offset + size:
            return [
                f"{case}: {name} at step {step}, element {first - offset}: "
                f"{float(values_now[first])!r}, recorded "
                f"{float(values_rec[first])!r} (differs "
                f"by {diff[first]:.3g}{' modulo 2 pi' if angle[first] else ''} > "
                f"tolerance {bound[first]:.3g} = {tol.atol:g} + {tol.rtol:g} x "
                f"{'pi' if angle[first] else '|recorded|'})"
            ]
        offset += int(size)
    return [f"{case}: {name} snapshot element {first} out of tolerance"]


def save(
    path: Path, recordings: dict[str, Recorded], tolerances: dict[str, Any]
) -> None:
    """Write every case's stored form into one compressed ``.npz``."""
    meta = {
        "format": FORMAT,
        "chunk": CHUNK,
        "snapshot": SNAPSHOT,
        "tolerances": tolerances,
        "cases": {
            case: {"steps": r.steps, "sums": r.sums, "fields": r.meta}
            for case, r in sorted(recordings.items())
        },
    }
    payload: dict[str, np.ndarray] = {
        "meta.json": np.frombuffer(json.dumps(meta, sort_keys=True).encode(), np.uint8)
    }
    for case, r in sorted(recordings.items()):
        for key, value in sorted(r.arrays.items()):
            payload[f"{case}::{key}"] = value
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **payload)  # type: ignore[arg-type]
    path.write_bytes(buffer.getvalue())


def load(path: Path) -> tuple[dict[str, Recorded], dict[str, Any]]:
    """Read what ``save`` wrote: the recordings and the stored meta."""
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(data["meta.json"].tobytes())
        if meta.get("format") != FORMAT or meta.get("chunk") != CHUNK:
            raise ValueError(
                f"{path}: golden format {meta.get('format')}, expected {FORMAT}"
            )
        arrays: dict[str, dict[str, np.ndarray]] = {}
        for key in data.files:
            if "::" in key:
                case, field = key.split("::", 1)
                arrays.setdefault(case, {})[field] = data[key]
    recordings = {
        case: Recorded(
            steps=entry["steps"],
            sums=entry["sums"],
            meta=entry["fields"],
            arrays=arrays.get(case, {}),
        )
        for case, entry in meta["cases"].items()
    }
    return recordings, meta
