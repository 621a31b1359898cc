"""The named layouts of the simulator's arrays: every row and column named once.

The step's arrays are component first, and every block of their rows or
columns has one name, defined here and read by every module that touches
it (the kernels, the simulator and its stages, the adapters, the info
builders and the episode optimum):

- the reference columns ``REF_*`` (``TABLE_FIELDS``): one robot's row of a
  reference table as ``ReferenceStore`` packs it; the step copies the
  columns ``ROW_FIELDS`` (all but ``side``, which no stage reads) into the
  state block;
- the state block ``STATE_*``: ``(STATE_SIZE, B, n)``, the simulator's
  whole state after a step (``STATE_BLOCKS`` lists its blocks in order);
- the observation ``OBS_*`` (``OBSERVATION_FIELDS``): what an agent sees;
- the step's parameters ``PARAM_*``, the interaction graph ``GRAPH_*``,
  the clock ``CLOCK_*`` and a step's noise draws ``NOISE_*``;
- the info block ``INFO_FIELDS``: the state rows of an agent's info dict,
  which ``kernels.agent_outputs`` copies into ``(B, m, INFO_SIZE)``;
  ``info_dict`` and ``info_arrays`` build the dicts from it.

The compiled kernels (``formation_env.sim.kernels``) take these as constants
when they compile; their on-disk cache is keyed on this file too
(``formation_env.compiled``), so a changed number compiles them again.
"""

from __future__ import annotations

from operator import itemgetter
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..model.unicycle import FloatArray

# ------------------------------------------------------- reference columns

TABLE_FIELDS = (
    "x",
    "y",
    "theta",
    "v_r",
    "omega_r",
    "separation",
    "bearing",
    "deviation",
    "separation2",
    "side",
)
"""The per-robot columns of a packed reference table, in order."""

(
    REF_X,
    REF_Y,
    REF_THETA,
    REF_V_R,
    REF_OMEGA_R,
    REF_SEPARATION,
    REF_BEARING,
    REF_DEVIATION,
    REF_SEPARATION2,
    REF_SIDE,
) = range(len(TABLE_FIELDS))
REF_POSE = slice(REF_X, REF_THETA + 1)
"""Columns of the reference pose ``x, y, theta``."""
REF_VELOCITY = slice(REF_V_R, REF_OMEGA_R + 1)
"""Columns of ``v_r, omega_r``."""
REF_FORMATION = slice(REF_SEPARATION, REF_SEPARATION2 + 1)
"""Columns of the desired ``(l_ij, psi_ij, beta_ij, l_kj)``."""
COLUMN = {name: k for k, name in enumerate(TABLE_FIELDS)}
"""Column of each field."""

ROW_FIELDS = TABLE_FIELDS[:REF_SIDE]
"""The columns a step reads into the state block: all but ``side`` (the
SSOC side is in the tables only; no stage reads it)."""
ROW_SIZE = len(ROW_FIELDS)

STORE_FIELDS = TABLE_FIELDS + ("offset_x", "offset_y")
"""The columns of ``ReferenceStore.data``: the table's, then the SBOC desired
position (4) in the leader's frame, ``l (cos psi, sin psi)``
(``geometry.sboc_offset_row``), computed once when a table is packed: the
step turns it by the leader's heading instead of taking the cosine and sine
of ``theta_i + psi``."""
REF_OFFSET_X, REF_OFFSET_Y = len(TABLE_FIELDS), len(TABLE_FIELDS) + 1

# ------------------------------------------------------------- observation

OBSERVATION_FIELDS = ("x_e", "y_e", "theta_e", "v_r", "omega_r")
"""An agent's observation, in order."""
OBS_X_E, OBS_Y_E, OBS_THETA_E, OBS_V_R, OBS_OMEGA_R = range(len(OBSERVATION_FIELDS))
OBS_SIZE = len(OBSERVATION_FIELDS)
OBS_ERROR = slice(OBS_X_E, OBS_THETA_E + 1)
"""The Kanayama error (5) ``x_e, y_e, theta_e``."""
OBS_POSITION = slice(OBS_X_E, OBS_Y_E + 1)
"""``x_e, y_e``: what ``observation_bound`` clips."""

# ------------------------------------------------------------- state block

STATE_POSE = slice(0, 3)
"""``x, y, theta``: the true poses."""
STATE_ACTION = slice(3, 5)
"""``v, omega`` applied in the step that led here."""
STATE_ROWS = slice(5, 14)
"""The reference rows ``ROW_FIELDS`` of this step."""
STATE_DESIRED = slice(14, 17)
"""The desired poses (SBOC (4), SSOC)."""
STATE_OBSERVATION = slice(17, 22)
"""The observations ``OBSERVATION_FIELDS`` (measured, delayed with realism)."""
STATE_COST = 22
"""The stage cost L (13) of the true error."""
STATE_FORMATION = slice(23, 27)
"""The actual ``(l_ij, psi_ij, beta_ij, l_kj)`` (a simulator ``with_formation``)."""
STATE_SIZE = 27
STATE_SIZE_NO_FORMATION = STATE_FORMATION.start
"""The block of a simulator that keeps no formation: every row but the last."""

STATE_BLOCKS: dict[str, slice] = {
    "pose": STATE_POSE,
    "action": STATE_ACTION,
    "rows": STATE_ROWS,
    "desired": STATE_DESIRED,
    "observation": STATE_OBSERVATION,
    "cost": slice(STATE_COST, STATE_COST + 1),
    "formation": STATE_FORMATION,
}
"""Every block of the state block, in order (``tests/test_layout.py`` holds
them to cover ``STATE_SIZE`` rows, each once)."""

# ------------------------------------------- parameters, graph and clock

PARAM_LOW = slice(0, 2)
"""``v_min, omega_min`` (22)."""
PARAM_HIGH = slice(2, 4)
"""``v_max, omega_max`` (22)."""
PARAM_TOLERANCE = 4
"""Actions beyond the limits by at most this are not flagged."""
PARAM_DT = 5
"""The control period, s."""
PARAM_WEIGHTS = slice(6, 9)
"""``q1, q2, q3`` (13)."""
PARAM_LAW = slice(9, 20)
"""``control.law_parameters`` of the leader's law."""
PARAM_SIZE = 20

GRAPH_FIRST, GRAPH_SECOND, GRAPH_SSOC = 0, 1, 2
"""Rows of the graph block ``(3, B, n)``: first leader, second leader, SSOC flag."""
GRAPH_SIZE = 3
CLOCK_TABLE, CLOCK_STEP, CLOCK_LAST = 0, 1, 2
"""Rows of the clock ``(3, B)``: the table, the step and the table's last step."""
CLOCK_SIZE = 3

# ----------------------------------------------------------- noise rows

NOISE_POSE = slice(0, 3)
"""Rows of a step's noise draws (``realism.NoiseStream.rows``): the
measurement noise of ``x, y, theta``."""
NOISE_ACTUATOR = slice(3, 5)
"""The actuator noise of ``v, omega``."""
NOISE_WIDTH = 5
"""Draws per robot and step."""

# -------------------------------------------------------------- info block


class InfoField(NamedTuple):
    """One entry of an agent's info dict, as the info block holds it."""

    key: str  # the key in the info dict
    rows: tuple[int, ...]  # the state rows it copies, in order
    columns: slice | int  # its columns in the info block (an int: a float)


def _rows_of(block: slice, part: slice | int | None = None) -> slice | int:
    """The state rows of ``part`` (columns of ``block``; None: all of it)."""
    if part is None:
        return block
    if isinstance(part, int):
        return block.start + part
    return slice(block.start + part.start, block.start + part.stop)


def _info_fields(*entries: tuple[str, slice | int]) -> tuple[InfoField, ...]:
    """The fields of ``(key, state rows)`` entries, in consecutive columns."""
    fields = []
    column = 0
    for key, rows in entries:
        if isinstance(rows, int):
            fields.append(InfoField(key, (rows,), column))
            column += 1
        else:
            span = tuple(range(rows.start, rows.stop))
            fields.append(InfoField(key, span, slice(column, column + len(span))))
            column += len(span)
    return tuple(fields)


INFO_FIELDS = _info_fields(
    ("desired_pose", STATE_DESIRED),
    ("reference_pose", _rows_of(STATE_ROWS, REF_POSE)),
    ("v_r", _rows_of(STATE_OBSERVATION, OBS_V_R)),  # as observed
    ("omega_r", _rows_of(STATE_OBSERVATION, OBS_OMEGA_R)),
    ("formation", STATE_FORMATION),
    ("formation_desired", _rows_of(STATE_ROWS, REF_FORMATION)),
    ("cost", STATE_COST),
    ("action_applied", STATE_ACTION),
)
"""An agent's info entries from the state, in the order of its info dict."""

INFO_ROWS = np.array([row for field in INFO_FIELDS for row in field.rows], np.intp)
"""The state rows of the info block ``(..., INFO_SIZE)``, column by column."""
INFO_SIZE = len(INFO_ROWS)
INFO_KEYS = tuple(field.key for field in INFO_FIELDS)
"""The keys of the info entries from the state (the env adds ``clipped``
and, with realism, its ``extra_info_keys``)."""

_INFO_COLUMNS = tuple((field.key, field.columns) for field in INFO_FIELDS)
_INFO_ENTRIES = tuple(
    (key, columns, isinstance(columns, int)) for key, columns in _INFO_COLUMNS
)
"""``(key, columns, is a float)`` of each entry, in order."""


def info_block(state: FloatArray) -> FloatArray:
    """The info block ``(..., INFO_SIZE)`` of state rows ``(STATE_SIZE, ...)``.

    What ``kernels.agent_outputs`` writes after a step, for any state (a
    reset's): ``state[:, 0, robots]`` gives one row per robot.
    """
    return np.moveaxis(np.take(state, INFO_ROWS, axis=0), 0, -1)


def info_dict(row: FloatArray) -> dict[str, Any]:
    """An agent's info entries from its row ``(INFO_SIZE,)`` of the info block.

    The arrays are views of ``row``; the scalars are Python floats.
    """
    values = row.tolist()
    return {
        key: values[columns] if scalar else row[columns]
        for key, columns, scalar in _INFO_ENTRIES
    }


_ARRAY_COLUMNS = tuple(c for _, c, scalar in _INFO_ENTRIES if not scalar)
"""The columns of the array entries, in order."""
_SCALAR_COLUMN = {key: c for key, c, scalar in _INFO_ENTRIES if scalar}
_V_R, _OMEGA_R, _COST = (_SCALAR_COLUMN[key] for key in ("v_r", "omega_r", "cost"))


class AgentInfos:
    """The info dicts of ``m`` agents from their info block ``(m, INFO_SIZE)``.

    What ``FormationEnv`` returns at every step: per agent, the entries
    ``INFO_KEYS`` (as ``info_dict``: views of the block and Python floats),
    then ``clipped``. Built for speed (the env builds ``m`` of them a step):
    one call makes the views of an agent's row, one ``tolist`` the floats of
    every row, and a dict display with the keys spelled out builds each
    dict (``tests/test_layout.py`` holds it to ``info_dict``).
    """

    def __init__(self, m: int) -> None:
        self._views = [
            itemgetter(*((a, columns) for columns in _ARRAY_COLUMNS)) for a in range(m)
        ]

    def __call__(
        self, block: FloatArray, agents: list[str], clipped: list[bool]
    ) -> dict[str, dict[str, Any]]:
        """``{agent: info}`` of the rows of ``block``, ``clipped`` one flag each."""
        infos = {}
        for agent, views, values, flag in zip(
            agents, self._views, block.tolist(), clipped, strict=True
        ):
            desired, reference, formation, formation_desired, applied = views(block)
            infos[agent] = {
                "desired_pose": desired,
                "reference_pose": reference,
                "v_r": values[_V_R],
                "omega_r": values[_OMEGA_R],
                "formation": formation,
                "formation_desired": formation_desired,
                "cost": values[_COST],
                "action_applied": applied,
                "clipped": flag,
            }
        return infos


def info_arrays(rows: FloatArray) -> dict[str, NDArray[np.float64]]:
    """The info entries of ``N`` agents, ``(N, ...)`` arrays (copies) of ``rows``.

    ``rows`` is ``(N, INFO_SIZE)``; a scalar entry is ``(N,)``.
    """
    return {key: rows[:, columns].copy() for key, columns in _INFO_COLUMNS}
