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
    path = tmp_path / "lamps.csv"
    path.write_text(text)
    with pytest.raises(LampFileError) as info:
        read_lamps_csv(path)
    assert str(info.value) == f"{path}: {message}" or str(info.value).startswith(f"{path}: {message}")
    assert "\n" not in str(info.value)


def test_comments_blank_lines_and_whole_numbers_written_with_a_point(tmp_path):
    path = tmp_path / "lamps.csv"
    path.write_text("# the room\nid,x_m,y_m,z_m,code\n\n3.0,0,0,2.5,5\n")
    lamps = read_lamps_csv(path)
    assert lamps.ids.tolist() == [3] and lamps.codes.tolist() == [5]


def test_unreadable_lamp_file(tmp_path):
    with pytest.raises(LampFileError, match="nope.csv: file: cannot read"):
        read_lamps_csv(tmp_path / "nope.csv")
