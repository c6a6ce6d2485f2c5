"""The lamp map: what the car knows about every street light (id -> world position).

Each lamp is a square emitting face (Table 1: 30 x 30 cm), horizontal, facing down,
its centre at ``positions_m`` (Table 1: 7 m high, 25 m apart, two rows 10 m apart).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class LampMap:
    """All lamps of a road.

    ids : array, shape (N,), int
        Lamp identification codes (what the lamp broadcasts), unique.
    positions_m : array, shape (N, 3)
        Centre of each emitting face in the world frame [m].
    size_m : array, shape (N,)
        Side of each square emitting face [m].
    luminance_cd_m2 : array, shape (N,)
        Luminance of each face when fully on [cd/m^2].
    """

    ids: np.ndarray
    positions_m: np.ndarray = field(repr=False)
    size_m: np.ndarray = field(repr=False)
    luminance_cd_m2: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        ids = np.asarray(self.ids, dtype=np.int64).reshape(-1)
        n = len(ids)
        pos = np.asarray(self.positions_m, dtype=float)
        if pos.shape != (n, 3):
            raise ValueError(f"positions_m must have shape ({n}, 3), got {pos.shape}")
        if len(np.unique(ids)) != n:
            raise ValueError("lamp ids must be unique")
        if not np.all(np.isfinite(pos)):
            raise ValueError("lamp positions must be finite")
        size = np.broadcast_to(np.asarray(self.size_m, dtype=float), (n,)).copy()
        lum = np.broadcast_to(np.asarray(self.luminance_cd_m2, dtype=float), (n,)).copy()
        if np.any(size <= 0) or np.any(lum < 0):
            raise ValueError("lamp size_m must be > 0 and luminance_cd_m2 >= 0")
        for name, value in (("ids", ids), ("positions_m", pos), ("size_m", size), ("luminance_cd_m2", lum)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "_index", {int(i): k for k, i in enumerate(ids)})

    @classmethod
    def rows(
        cls,
        rows_x_m: tuple[float, ...] = (-5.0, 5.0),
        spacing_m: float = 25.0,
        height_m: float = 7.0,
        first_y_m: float = 0.0,
        count_per_row: int = 40,
        size_m: float = 0.3,
        luminance_cd_m2: float = 4096.0,
        first_id: int = 1,
    ) -> "LampMap":
        """Lamps in straight rows along the road (Table 1 defaults).

        Ids are numbered row by row from ``first_id``: row 0 gets
        ``first_id .. first_id + count_per_row - 1``, and so on.
        """
        ys = first_y_m + spacing_m * np.arange(count_per_row)
        pos = np.array([(x, y, height_m) for x in rows_x_m for y in ys], dtype=float).reshape(-1, 3)
        ids = first_id + np.arange(len(pos))
        return cls(ids, pos, size_m, luminance_cd_m2)

    def __len__(self) -> int:
        return len(self.ids)

    def index_of(self, lamp_ids) -> np.ndarray:
        """Row indices (M,) of the given lamp ids; raise KeyError for unknown ids."""
        try:
            return np.array([self._index[int(i)] for i in np.atleast_1d(lamp_ids)], dtype=np.int64)
        except KeyError as exc:
            raise KeyError(f"lamp id {exc.args[0]} is not in the map") from None

    def has(self, lamp_id: int) -> bool:
        return int(lamp_id) in self._index

    def position_of(self, lamp_ids) -> np.ndarray:
        """World positions (M, 3) [m] of the given lamp ids."""
        return self.positions_m[self.index_of(lamp_ids)]

    def corners_m(self) -> np.ndarray:
        """Corners of every horizontal emitting face, shape (N, 4, 3) [m], in order
        (-x,-y), (+x,-y), (+x,+y), (-x,+y) around the centre."""
        h = self.size_m[:, None] / 2.0
        offsets = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=float)
        return self.positions_m[:, None, :] + offsets[None, :, :] * h[:, :, None]
