"""The lamp map: what the car knows about every street light (id -> world position).

Each lamp is a square emitting face (Table 1: 30 x 30 cm), horizontal, facing down,
its centre at ``positions_m`` (Table 1: 7 m high, 25 m apart, two rows 10 m apart).
What a lamp broadcasts may be listed too: its Manchester code (``codes``) or its tone
(``frequencies_hz``).

Lamp file (``read_lamps_csv`` / ``write_lamps_csv``), ``lamps.csv``::

    id,x_m,y_m,z_m,code,frequency_hz
    0,0.3556,0.3683,2.46,0,2000.0

One lamp per line after the header: ``id`` (an integer, unique), the centre of its
emitting face ``x_m, y_m, z_m`` in a right-handed world frame, z up [m]; optional
columns ``code`` (the Manchester code it broadcasts, an integer >= 0),
``frequency_hz`` (its tone [Hz]), ``size_m`` (side of its face [m], per lamp: lamps
of a street may differ) and ``luminance_cd_m2`` [cd/m^2]. An optional column, when
present, has a value on every line. Blank lines and lines starting with ``#`` are
skipped. Bad input (a duplicate id, NaN, a missing or unknown column, a value that is
not a number) raises ``LampFileError``, one line naming the file, the line and the
column: ``lamps.csv: line 4: id: 3 is given twice (line 2)``.

A surveyed map may give lamps by latitude and longitude instead (WGS84, degrees) and
their ellipsoidal height ``alt_m`` [m], columns ``lat_deg,lon_deg,alt_m``: each such
lamp is converted (``pymap3d.geodetic2enu``) to the local east-north-up frame of an
origin, x east, y north, z up [m]. The origin is the caller's ``origin`` = (lat_deg,
lon_deg, alt_m) (a scenario's ``[lights] origin_lat_deg / origin_lon_deg /
origin_alt_m``), else the first geodetic lamp's latitude and longitude at altitude
0 m (so ``alt_m`` is then the height above the ellipsoid). Give the road's altitude
at the origin as ``origin_alt_m`` to make z the height above the road, the frame the
receiver's flat-road bootstrap assumes (vehicle origin on the ground, z = 0). ENU is a
plane tangent at the origin: over 1 km a lamp on the ellipsoid's level drops
d^2 / 2R = 8 cm below it, as it does in reality; a flat simulated road does not.

A file may have both sets of columns, each lamp filling one set and leaving the other
empty (a street surveyed partly on site, partly from a local plan): its x_m, y_m, z_m
are then in the origin's ENU frame, and such a mixed file needs the caller's
``origin``. A line with both positions, a partial one or none, a latitude beyond
+-90 deg or a longitude beyond +-180 deg is a one-line ``LampFileError`` too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from positioning.textfile import csv_number, read_csv, write_text_atomic

# What a lamp file's lamps are when it does not say (Table 1's faces).
DEFAULT_SIZE_M = 0.3
DEFAULT_LUMINANCE_CD_M2 = 4096.0
CSV_REQUIRED = ("id", "x_m", "y_m", "z_m")
CSV_OPTIONAL = ("code", "frequency_hz", "size_m", "luminance_cd_m2")
CSV_GEODETIC = ("lat_deg", "lon_deg", "alt_m")  # instead of x_m, y_m, z_m (or beside them, one set per lamp)


class LampFileError(ValueError):
    """A lamp file that cannot be used: one line, ``<file>: line <n>: <column>: <what>``."""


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
    codes : array, shape (N,), int, or None
        The Manchester code each lamp broadcasts (>= 0; codes may repeat). None: not
        given, a lamp then broadcasts ``id mod 2**id_bits`` (``broadcast_codes``).
    frequencies_hz : array, shape (N,), or None
        The tone each lamp blinks [Hz] (> 0; Luxapose's scheme). None: not given.
    """

    ids: np.ndarray
    positions_m: np.ndarray = field(repr=False)
    size_m: np.ndarray = field(repr=False)
    luminance_cd_m2: np.ndarray = field(repr=False)
    codes: np.ndarray | None = field(default=None, repr=False)
    frequencies_hz: np.ndarray | None = field(default=None, repr=False)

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
        fields = [("ids", ids), ("positions_m", pos), ("size_m", size), ("luminance_cd_m2", lum)]
        if self.codes is not None:
            raw = np.asarray(self.codes).reshape(-1)
            codes = raw.astype(np.int64)
            if codes.shape != (n,) or not np.array_equal(codes, raw) or np.any(codes < 0):
                raise ValueError(f"codes must be {n} integers >= 0, got {self.codes!r}")
            fields.append(("codes", codes))
        if self.frequencies_hz is not None:
            freq = np.asarray(self.frequencies_hz, dtype=float).reshape(-1)
            if freq.shape != (n,) or not np.all(np.isfinite(freq)) or np.any(freq <= 0):
                raise ValueError(f"frequencies_hz must be {n} finite frequencies > 0 [Hz], got {self.frequencies_hz!r}")
            fields.append(("frequencies_hz", freq))
        for name, value in fields:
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

    def broadcast_codes(self, id_bits: int) -> np.ndarray:
        """The Manchester code (N,) each lamp broadcasts: ``codes`` when given, else
        ``id mod 2**id_bits`` (``positioning.vlc.packet``)."""
        if self.codes is not None:
            return self.codes
        return self.ids % (1 << int(id_bits))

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


# --- the lamp file ---------------------------------------------------------------------

def geodetic_to_enu(lat_deg, lon_deg, alt_m, origin: tuple[float, float, float]) -> np.ndarray:
    """WGS84 points (latitude, longitude [deg], ellipsoidal height [m]; arrays of one
    shape (N,)) in the east-north-up frame of ``origin`` = (lat_deg, lon_deg, alt_m):
    (N, 3) [m], x east, y north, z up (``pymap3d.geodetic2enu``)."""
    import pymap3d

    lat0, lon0, alt0 = (float(v) for v in origin)
    e, n, u = pymap3d.geodetic2enu(np.asarray(lat_deg, float), np.asarray(lon_deg, float), np.asarray(alt_m, float),
                                   lat0, lon0, alt0)
    return np.stack([np.asarray(e, float), np.asarray(n, float), np.asarray(u, float)], axis=-1).reshape(-1, 3)


def read_lamps_csv(path, size_m: float = DEFAULT_SIZE_M, luminance_cd_m2: float = DEFAULT_LUMINANCE_CD_M2,
                   origin: tuple[float, float, float] | None = None) -> LampMap:
    """The lamp map of a lamp file (module docstring); ``size_m`` and
    ``luminance_cd_m2`` for a file without those columns; ``origin`` (lat_deg, lon_deg,
    alt_m) the ENU origin of geodetic lamps (None: the first one's latitude and
    longitude at 0 m). LampFileError (one line) on bad input."""
    where = str(path)
    rows = read_csv(path, ("id",), CSV_REQUIRED[1:] + CSV_GEODETIC + CSV_OPTIONAL, LampFileError, comments=True)
    header = list(rows[0][1]) if rows else list(CSV_REQUIRED)
    head_line = _header_line(path)
    sets = [cols for cols in (CSV_REQUIRED[1:], CSV_GEODETIC) if any(c in header for c in cols)] or [CSV_REQUIRED[1:]]
    for cols in sets:
        for column in cols:
            if column not in header:
                raise LampFileError(f"{where}: line {head_line}: {column}: missing column (need "
                                    f"{','.join(CSV_REQUIRED)} or id,{','.join(CSV_GEODETIC)})")
    position_columns = {c for cols in sets for c in cols}
    values: dict[str, list] = {c: [] for c in header if c not in position_columns}
    xyz, geo, geo_rows, xyz_lines, geo_lines = [], [], [], [], []
    first_line_of: dict[int, int] = {}
    for line, cells in rows:
        at = f"{where}: line {line}"
        for column, cell in cells.items():
            if column not in position_columns:
                values[column].append(csv_number(cell, at, column, LampFileError, whole=column in ("id", "code")))
        lamp_id = values["id"][-1]
        if lamp_id in first_line_of:
            raise LampFileError(f"{where}: line {line}: id: {lamp_id} is given twice (line {first_line_of[lamp_id]})")
        first_line_of[lamp_id] = line
        given = [cols for cols in sets if any(cells[c] != "" for c in cols)]
        if len(given) > 1:
            raise LampFileError(f"{at}: {CSV_GEODETIC[0]}: gives both {','.join(CSV_REQUIRED[1:])} and "
                                f"{','.join(CSV_GEODETIC)} (one position per lamp)")
        cols = given[0] if given else sets[0]
        if not given and len(sets) > 1:
            raise LampFileError(f"{at}: {cols[0]}: missing value (a position: {','.join(CSV_REQUIRED[1:])} or "
                                f"{','.join(CSV_GEODETIC)})")
        point = [csv_number(cells[c], at, c, LampFileError) for c in cols]
        if cols == CSV_GEODETIC:
            if abs(point[0]) > 90:
                raise LampFileError(f"{at}: lat_deg: must be in [-90, 90] deg, got {point[0]}")
            if abs(point[1]) > 180:
                raise LampFileError(f"{at}: lon_deg: must be in [-180, 180] deg, got {point[1]}")
            geo_rows.append(len(first_line_of) - 1)
            geo.append(point)
            geo_lines.append(line)
        else:
            xyz.append(point)
            xyz_lines.append(line)
        checks = (("code", lambda v: v >= 0, "must be >= 0"), ("frequency_hz", lambda v: v > 0, "must be > 0 [Hz]"),
                  ("size_m", lambda v: v > 0, "must be > 0 [m]"), ("luminance_cd_m2", lambda v: v >= 0, "must be >= 0"))
        for column, ok, what in checks:
            if column in values and not ok(values[column][-1]):
                raise LampFileError(f"{where}: line {line}: {column}: {what}, got {values[column][-1]}")
    n = len(values["id"])
    pos = np.zeros((n, 3))
    is_geo = np.zeros(n, bool)
    is_geo[geo_rows] = True
    if xyz:
        pos[~is_geo] = np.array(xyz, dtype=float)
    if geo:
        if xyz and origin is None:
            raise LampFileError(f"{where}: line {geo_lines[0]}: lat_deg: a file that mixes x_m,y_m,z_m lamps (line "
                                f"{xyz_lines[0]}) and lat_deg,lon_deg,alt_m lamps needs the ENU origin of its x, y, z "
                                f"from the caller (origin_lat_deg, origin_lon_deg, origin_alt_m)")
        g = np.array(geo, dtype=float)
        pos[is_geo] = geodetic_to_enu(g[:, 0], g[:, 1], g[:, 2], origin if origin is not None else (g[0, 0], g[0, 1], 0.0))
    return LampMap(np.array(values["id"], dtype=np.int64), pos,
                   np.array(values["size_m"], float) if "size_m" in values else size_m,
                   np.array(values["luminance_cd_m2"], float) if "luminance_cd_m2" in values else luminance_cd_m2,
                   codes=np.array(values["code"], np.int64) if "code" in values else None,
                   frequencies_hz=np.array(values["frequency_hz"], float) if "frequency_hz" in values else None)


def _header_line(path) -> int:
    """The line number of a lamp file's header (the first line neither blank nor a comment)."""
    try:
        lines = Path(path).read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError):
        return 1
    return next((k + 1 for k, text in enumerate(lines) if text.strip().strip(",") and not text.lstrip().startswith("#")), 1)


def lamps_csv(lamps: LampMap) -> str:
    """The lamp file's text (``write_lamps_csv``): floats as Python's ``repr`` (read
    back exactly); ``size_m`` and ``luminance_cd_m2`` only where they differ from the
    defaults on some lamp."""
    columns = list(CSV_REQUIRED)
    data = [lamps.ids.tolist(), *(lamps.positions_m[:, k].tolist() for k in range(3))]
    for column, arr, default in (("code", lamps.codes, None), ("frequency_hz", lamps.frequencies_hz, None),
                                 ("size_m", lamps.size_m, DEFAULT_SIZE_M),
                                 ("luminance_cd_m2", lamps.luminance_cd_m2, DEFAULT_LUMINANCE_CD_M2)):
        if arr is not None and (default is None or np.any(arr != default)):
            columns.append(column)
            data.append(arr.tolist())
    lines = [",".join(columns)]
    for row in zip(*data):
        lines.append(",".join(str(v) if isinstance(v, int) else repr(float(v)) for v in row))
    return "\n".join(lines) + "\n"


def write_lamps_csv(path, lamps: LampMap) -> None:
    """Write a lamp file (atomically: the old file or the new one, never half)."""
    write_text_atomic(path, lamps_csv(lamps))
