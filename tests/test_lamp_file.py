"""The lamp file (positioning.lamps: lamps.csv) and the map's broadcast codes and tones."""

from __future__ import annotations

import numpy as np
import pytest

from positioning.lamps import LampFileError, LampMap, lamps_csv, read_lamps_csv, write_lamps_csv


def test_round_trip_is_exact_with_every_optional_column(tmp_path, rng):
    n = 7
    lamps = LampMap(rng.permutation(100)[:n], rng.normal(0, 3, (n, 3)), rng.uniform(0.05, 0.5, n),
                    rng.uniform(100, 9000, n), codes=rng.integers(0, 64, n), frequencies_hz=rng.uniform(1e3, 1e4, n))
    write_lamps_csv(tmp_path / "lamps.csv", lamps)
    back = read_lamps_csv(tmp_path / "lamps.csv")
    for name in ("ids", "positions_m", "size_m", "luminance_cd_m2", "codes", "frequencies_hz"):
        assert np.array_equal(getattr(back, name), getattr(lamps, name)), name


def test_round_trip_without_optional_columns_keeps_them_absent(tmp_path):
    lamps = LampMap.rows(count_per_row=3)
    text = lamps_csv(lamps)
    assert text.splitlines()[0] == "id,x_m,y_m,z_m"  # Table 1's size and luminance are the defaults
    (tmp_path / "lamps.csv").write_text(text)
    back = read_lamps_csv(tmp_path / "lamps.csv")
    assert back.codes is None and back.frequencies_hz is None
    assert np.array_equal(back.positions_m, lamps.positions_m) and np.array_equal(back.ids, lamps.ids)


def test_broadcast_codes_are_the_given_codes_or_the_id_mod_2_to_the_bits():
    lamps = LampMap.rows(count_per_row=40)  # ids 1..80
    assert lamps.broadcast_codes(6)[63] == 0 and lamps.broadcast_codes(6)[0] == 1  # id 64 -> 0, id 1 -> 1
    given = LampMap(lamps.ids, lamps.positions_m, 0.3, 1.0, codes=np.arange(80) % 7)
    assert np.array_equal(given.broadcast_codes(6), np.arange(80) % 7)


@pytest.mark.parametrize("text, message", [
    ("id,x_m,y_m,z_m\n1,0,0,2.5\n2,1,0,2.5\n1,2,0,2.5\n", "line 4: id: 1 is given twice (line 2)"),
    ("id,x_m,y_m,z_m\n1,0,nan,2.5\n", "line 2: y_m: needs a finite number, got 'nan'"),
    ("id,x_m,z_m\n1,0,2.5\n", "line 1: y_m: missing column"),
    ("id,x_m,y_m,z_m\n1,0,zero,2.5\n", "line 2: y_m: needs a number, got 'zero'"),
    ("id,x_m,y_m,z_m\n1.5,0,0,2.5\n", "line 2: id: needs a whole number, got '1.5'"),
    ("id,x_m,y_m,z_m\n1,0,0\n", "line 2: z_m: needs 4 values"),
    ("id,x_m,y_m,z_m,frequency_hz\n1,0,0,2.5,\n", "line 2: frequency_hz: missing value"),
    ("id,x_m,y_m,z_m,frequency_hz\n1,0,0,2.5,-3\n", "line 2: frequency_hz: must be > 0"),
    ("id,x_m,y_m,z_m,colour\n1,0,0,2.5,red\n", "line 1: colour: unknown column"),
    ("", "line 1: header: missing"),
])
def test_bad_lamp_file_names_the_file_the_line_and_the_column(tmp_path, text, message):
    _assert_refused_in_one_line(tmp_path, text, message)


def _assert_refused_in_one_line(tmp_path, text: str, message: str) -> None:
    """``text`` as a lamps.csv is refused with one line: the file, then ``message``."""
    path = tmp_path / "lamps.csv"
    path.write_text(text)
    with pytest.raises(LampFileError) as info:
        read_lamps_csv(path)
    assert str(info.value).startswith(f"{path}: {message}"), str(info.value)
    assert "\n" not in str(info.value)


def test_comments_blank_lines_and_whole_numbers_written_with_a_point(tmp_path):
    path = tmp_path / "lamps.csv"
    path.write_text("# the room\nid,x_m,y_m,z_m,code\n\n3.0,0,0,2.5,5\n")
    lamps = read_lamps_csv(path)
    assert lamps.ids.tolist() == [3] and lamps.codes.tolist() == [5]


def test_unreadable_lamp_file(tmp_path):
    with pytest.raises(LampFileError, match="nope.csv: file: cannot read"):
        read_lamps_csv(tmp_path / "nope.csv")


# --- surveyed maps: lamps by latitude and longitude, sizes per lamp ---------------------

WGS84_A, WGS84_E2 = 6378137.0, 6.69437999014e-3  # the ellipsoid's semi-major axis [m], first eccentricity^2


def test_geodetic_lamps_become_east_north_up_of_the_origin_by_hand_values(tmp_path):
    # by hand: a degree of latitude is the meridian's radius of curvature M = a (1 - e^2) /
    # (1 - e^2 sin^2 lat)^1.5 times pi / 180 (111.0 km at 37 deg); a degree of longitude
    # at the equator is a pi / 180 = 111.32 km
    lat0 = 37.0
    M = WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * np.sin(np.radians(lat0)) ** 2) ** 1.5
    path = tmp_path / "lamps.csv"
    path.write_text("id,lat_deg,lon_deg,alt_m\n1,37.0,127.0,8.0\n2,37.001,127.0,8.0\n3,0.0,0.001,30.0\n")
    north = read_lamps_csv(path, origin=(lat0, 127.0, 0.0)).positions_m
    assert north[0] == pytest.approx([0.0, 0.0, 8.0], abs=1e-6)
    assert north[1, 0] == pytest.approx(0.0, abs=1e-6) and north[1, 1] == pytest.approx(M * np.radians(0.001), abs=0.01)
    assert north[1, 1] == pytest.approx(111.0, abs=0.1)  # ~111 m north
    assert north[1, 2] == pytest.approx(8.0 - 111.0**2 / (2 * 6.37e6), abs=1e-4)  # the tangent plane: 1 mm drop
    east = read_lamps_csv(path, origin=(0.0, 0.0, 10.0)).positions_m[2]
    assert east == pytest.approx([WGS84_A * np.radians(0.001), 0.0, 20.0], abs=0.01)  # 111.32 m east, 20 m up
    # no origin: the first lamp's latitude and longitude at 0 m, so z is the height above the ellipsoid
    assert np.array_equal(read_lamps_csv(path).positions_m[:2], north[:2])


def test_a_mixed_file_places_its_xyz_lamps_in_the_origins_frame(tmp_path):
    path = tmp_path / "lamps.csv"
    path.write_text("id,x_m,y_m,z_m,lat_deg,lon_deg,alt_m\n1,5.0,0.0,7.0,,,\n2,,,,37.001,127.0,40.0\n")
    lamps = read_lamps_csv(path, origin=(37.0, 127.0, 31.0))
    assert lamps.positions_m[0].tolist() == [5.0, 0.0, 7.0]
    assert lamps.positions_m[1] == pytest.approx([0.0, 110.98, 9.0], abs=0.01)


def test_sizes_per_lamp_and_geodetic_lamps_round_trip_through_the_xyz_file(tmp_path):
    path = tmp_path / "lamps.csv"
    path.write_text("id,lat_deg,lon_deg,alt_m,size_m,code\n"
                    "4,37.0,127.0,38.0,0.25,4\n9,37.0002,127.00001,40.0,0.4,9\n2,37.0004,126.99999,36.5,0.3,2\n")
    lamps = read_lamps_csv(path, origin=(37.0, 127.0, 30.0))
    assert lamps.size_m.tolist() == [0.25, 0.4, 0.3] and lamps.ids.tolist() == [4, 9, 2]
    assert lamps.positions_m[:, 2] == pytest.approx([8.0, 10.0, 6.5], abs=0.01)  # mixed heights
    write_lamps_csv(tmp_path / "back.csv", lamps)
    assert (tmp_path / "back.csv").read_text().splitlines()[0] == "id,x_m,y_m,z_m,code,size_m"
    back = read_lamps_csv(tmp_path / "back.csv")
    for name in ("ids", "positions_m", "size_m", "codes"):
        assert np.array_equal(getattr(back, name), getattr(lamps, name)), name


@pytest.mark.parametrize("text, message", [
    ("id,x_m,y_m,z_m,lat_deg,lon_deg,alt_m\n1,0,0,7,37,127,40\n",
     "line 2: lat_deg: gives both x_m,y_m,z_m and lat_deg,lon_deg,alt_m (one position per lamp)"),
    ("id,x_m,y_m,z_m,lat_deg,lon_deg,alt_m\n1,0,0,7,,,\n2,,,,37,127,40\n",
     "line 3: lat_deg: a file that mixes x_m,y_m,z_m lamps (line 2) and lat_deg,lon_deg,alt_m lamps needs"),
    ("id,x_m,y_m,z_m,lat_deg,lon_deg,alt_m\n1,,,,,,\n", "line 2: x_m: missing value (a position"),
    ("id,x_m,y_m,z_m,lat_deg,lon_deg,alt_m\n1,,,,37,,40\n", "line 2: lon_deg: missing value"),
    ("id,lat_deg,lon_deg,alt_m\n1,37,127,nan\n", "line 2: alt_m: needs a finite number, got 'nan'"),
    ("id,lat_deg,lon_deg,alt_m\n1,37,127,40\n2,37.1,127,40\n1,37.2,127,40\n", "line 4: id: 1 is given twice (line 2)"),
    ("id,lat_deg,lon_deg,alt_m\n1,91,127,40\n", "line 2: lat_deg: must be in [-90, 90] deg, got 91.0"),
    ("id,lat_deg,lon_deg,alt_m\n1,37,-181,40\n", "line 2: lon_deg: must be in [-180, 180] deg, got -181.0"),
    ("# map\nid,lat_deg,alt_m\n1,37,40\n", "line 2: lon_deg: missing column (need id,x_m,y_m,z_m or id,lat_deg,lon_deg,alt_m)"),
    ("id,lat_deg,lon_deg,alt_m,size_m\n1,37,127,40,0\n", "line 2: size_m: must be > 0 [m], got 0.0"),
])
def test_bad_geodetic_lamp_file_is_one_line_naming_the_line_and_the_column(tmp_path, text, message):
    _assert_refused_in_one_line(tmp_path, text, message)
