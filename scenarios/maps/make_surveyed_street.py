"""Make ``surveyed_street.csv``: a street lit as real ones are, for ``scenarios/surveyed_map.toml``.

Two rows of lamps beside a north-running road (world X east = across the road, Y north =
along it), each lamp placed as a survey finds it: spacing 20-40 m along its row, a
quarter of a metre off the row's line, face heights 6-10 m and face sizes 0.25-0.4 m.
Most lamps are written as a GNSS survey gives them (``lat_deg,lon_deg,alt_m``, WGS84,
10 decimals of a degree: 0.01 mm), every fifth as a local plan does (``x_m,y_m,z_m`` in
the east-north-up frame of the scenario's origin). The geodetic ones are converted with
``pymap3d.enu2geodetic`` from the origin below, so reading the file back with that origin
(``positioning.lamps.read_lamps_csv``) gives the intended positions to ~1e-5 m.

    .venv/bin/python scenarios/maps/make_surveyed_street.py   # rewrites the file (seeded)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pymap3d

# the scenario's [lights] origin_lat_deg / origin_lon_deg / origin_alt_m: the road's
# surface at world (0, 0), in Seoul (the paper's authors' city), 38 m above the ellipsoid
ORIGIN = (37.5665, 126.978, 38.0)
ROWS_X_M = (-5.0, 5.0)  # each row's line [m]
FIRST_Y_M, LAST_Y_M = -30.0, 720.0  # the drive covers y = 0 .. 333 m and sees ~250 m ahead
SEED = 2017


def lamps(rng: np.random.Generator) -> list[tuple[float, float, float, float]]:
    """(x, y, z, size) [m] of every lamp, row by row."""
    out = []
    for x0 in ROWS_X_M:
        y = FIRST_Y_M + rng.uniform(0.0, 20.0)
        while y <= LAST_Y_M:
            out.append((x0 + rng.uniform(-0.25, 0.25), y, rng.uniform(6.0, 10.0), rng.uniform(0.25, 0.4)))
            y += rng.uniform(20.0, 40.0)
    return out


def main() -> None:
    rng = np.random.default_rng(SEED)
    lines = ["# A surveyed street (scenarios/surveyed_map.toml; made by make_surveyed_street.py, seed "
             f"{SEED}): lamps by WGS84 latitude/longitude and ellipsoidal height, every fifth by x, y, z in "
             f"the east-north-up frame of the origin {ORIGIN} (lat, lon [deg], alt [m])",
             "id,lat_deg,lon_deg,alt_m,x_m,y_m,z_m,size_m"]
    for k, (x, y, z, size) in enumerate(lamps(rng)):
        lamp_id = k + 1
        if lamp_id % 5 == 0:
            lines.append(f"{lamp_id},,,,{x:.4f},{y:.4f},{z:.4f},{size:.3f}")
        else:
            lat, lon, alt = pymap3d.enu2geodetic(x, y, z, *ORIGIN)
            lines.append(f"{lamp_id},{float(lat):.10f},{float(lon):.10f},{float(alt):.4f},,,,{size:.3f}")
    out = Path(__file__).with_name("surveyed_street.csv")
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"{out}: {len(lines) - 2} lamps")


if __name__ == "__main__":
    main()
