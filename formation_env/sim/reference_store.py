"""The reference tables of a simulator, packed for the step kernel.

``S`` reference tables (``formation_env.scenarios.reference.ReferenceTable``) of ``n``
robots, each with its interaction graph and obstacles, packed into one
array ``(S, T, F, n)`` of the columns ``layout.STORE_FIELDS`` (the table's
``TABLE_FIELDS`` and the SBOC offsets computed from them): a formation's
reference row of a step is one contiguous block, and its first
``layout.ROW_SIZE`` columns (``ROW_FIELDS``) are what a step copies into
the state (the fused step reads the offsets too). Tables
shorter than the longest are padded with their last row. A table can be
replaced (a randomized scenario draws a new one every episode).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..model.geometry import sboc_offsets
from ..model.unicycle import FloatArray
from ..scenarios.reference import InteractionGraph, ReferenceTable
from .layout import (
    REF_BEARING,
    REF_OFFSET_X,
    REF_OFFSET_Y,
    REF_POSE,
    REF_SEPARATION,
    REF_V_R,
    ROW_SIZE,
    STORE_FIELDS,
    TABLE_FIELDS,
)
from .obstacles import FAR, pack_polygons


def _grown(a: NDArray[Any], axis: int) -> NDArray[Any]:
    """``a`` with one more (zero) entry along ``axis``."""
    shape = list(a.shape)
    shape[axis] = 1
    return np.concatenate((a, np.zeros(shape, dtype=a.dtype)), axis=axis)


class ReferenceStore:
    """``S`` reference tables of ``n`` robots with their graphs and obstacles.

    Attributes:
        data: ``(S, T, F, n)`` the packed tables (``STORE_FIELDS``).
        time: ``(S, T)`` their time grids (padded with the last time).
        last_step: ``(S,)`` the last step of each table (``T_s - 1``).
        graph: ``(S, 3, n)`` int: each robot's first leader, second leader,
            and whether it uses SSOC.
        volatile: ``(S,)`` tables replaced since they were added.
    """

    def __init__(self, n_robots: int) -> None:
        self.n_robots = n_robots
        self.data = np.zeros((0, 1, len(STORE_FIELDS), n_robots))
        self.time = np.zeros((0, 1))
        self.last_step = np.zeros(0, dtype=np.intp)
        self.graph = np.zeros((0, 3, n_robots), dtype=np.intp)
        self.volatile = np.zeros(0, dtype=bool)
        self._polygons: list[tuple[FloatArray, ...]] = []
        self.obstacles = np.zeros((0, 0, 3, 2))
        self.obstacle_mask = np.zeros((0, 0), dtype=bool)

    @property
    def size(self) -> int:
        """Number of tables ``S``."""
        return int(self.data.shape[0])

    def add(
        self,
        table: ReferenceTable,
        graph: InteractionGraph,
        obstacles: Sequence[FloatArray] = (),
    ) -> int:
        """Append a table with its graph and obstacles; returns its index."""
        self._check(table, graph)
        index = self.size
        self.data = _grown(self.data, 0)
        self.time = _grown(self.time, 0)
        self.last_step = _grown(self.last_step, 0)
        self.graph = _grown(self.graph, 0)
        self.volatile = _grown(self.volatile, 0)
        self._polygons.append(tuple(obstacles))
        self._pack_obstacles()
        self._fill(index, table, graph)
        return index

    def replace(
        self,
        index: int,
        table: ReferenceTable,
        graph: InteractionGraph,
        obstacles: Sequence[FloatArray] | None = None,
    ) -> None:
        """Replace table ``index`` (``obstacles`` None keeps its obstacles)."""
        self._check(table, graph)
        self._fill(index, table, graph)
        self.volatile[index] = True
        if obstacles is not None:
            self._polygons[index] = tuple(obstacles)
            self._pack_obstacles()

    def polygons(self, index: int) -> tuple[FloatArray, ...]:
        """The obstacles (polygons ``(m, 2)``) of table ``index``."""
        return self._polygons[index]

    @property
    def has_obstacles(self) -> bool:
        """Whether any table has an obstacle."""
        return self.obstacles.shape[1] > 0

    def rows(
        self, table_index: NDArray[np.intp], step_index: NDArray[np.intp]
    ) -> FloatArray:
        """``(ROW_SIZE, k, n)`` the rows of steps ``step_index`` of ``table_index``.

        The columns ``layout.ROW_FIELDS``: what a step reads into its state.
        """
        tables, length, fields, n = self.data.shape
        flat = self.data.reshape(tables * length, fields, n)  # a view
        rows = flat.take(table_index * length + step_index, axis=0)  # (k, F, n)
        return np.ascontiguousarray(rows[:, :ROW_SIZE].transpose(1, 0, 2))

    def stacked(self) -> ReferenceTable:
        """The tables as one ``ReferenceTable`` ``(S, T_max, ...)`` (views)."""
        p = self.data
        return ReferenceTable(
            self.time,
            p[:, :, REF_POSE].transpose(0, 1, 3, 2),
            *(p[:, :, k] for k in range(REF_V_R, len(TABLE_FIELDS))),
        )

    # ------------------------------------------------------------- helpers

    def _check(self, table: ReferenceTable, graph: InteractionGraph) -> None:
        if graph.n_robots != self.n_robots or table.pose.shape[1] != self.n_robots:
            raise ValueError(
                f"every table needs {self.n_robots} robots, got {graph.n_robots}"
            )

    def _fill(self, index: int, table: ReferenceTable, graph: InteractionGraph) -> None:
        rows = table.time.shape[0]
        length = self.data.shape[1]
        if rows > length:  # grow the store: pad every table with its last row
            extra = rows - length
            self.data = np.concatenate(
                (self.data, np.repeat(self.data[:, -1:], extra, axis=1)), axis=1
            )
            self.time = np.concatenate(
                (self.time, np.repeat(self.time[:, -1:], extra, axis=1)), axis=1
            )
        store = self.data[index]  # (T, F, n) view
        store[:rows, REF_POSE] = table.pose.transpose(0, 2, 1)
        for column, name in enumerate(TABLE_FIELDS[REF_V_R:], start=REF_V_R):
            store[:rows, column] = getattr(table, name)
        sboc_offsets(
            store[:rows, REF_SEPARATION],
            store[:rows, REF_BEARING],
            store[:rows, REF_OFFSET_X],
            store[:rows, REF_OFFSET_Y],
        )
        store[rows:] = store[rows - 1 : rows]
        self.time[index, :rows] = table.time
        self.time[index, rows:] = table.time[-1]
        self.last_step[index] = rows - 1
        self.graph[index] = (graph.first, graph.second, graph.is_ssoc)

    def _pack_obstacles(self) -> None:
        """All tables' obstacles as ``(S, K, M, 2)`` vertices and a ``(S, K)`` mask."""
        count = max((len(p) for p in self._polygons), default=0)
        width = max((len(v) for p in self._polygons for v in p), default=3)
        self.obstacles = np.full((len(self._polygons), count, width, 2), FAR)
        self.obstacle_mask = np.zeros((len(self._polygons), count), dtype=bool)
        for index, polygons in enumerate(self._polygons):
            if polygons:
                packed, valid = pack_polygons(polygons, width)
                self.obstacles[index, : len(polygons)] = packed
                self.obstacle_mask[index, : len(polygons)] = valid
