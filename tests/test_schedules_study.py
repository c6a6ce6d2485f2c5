"""``drive-sim schedules``: the share of short frames against accuracy and first-fix time."""

from __future__ import annotations


def test_the_schedules_study_writes_its_table(tmp_path, capsys):
    """``drive-sim schedules --quick``: the two-share smoke run, its files and its physics."""
    from drive_sim import cli

    assert cli.main(["schedules", "--quick", "--out", str(tmp_path), "--quiet"]) == 0
    assert "| 1 in 2 | staggered |" in capsys.readouterr().out
    import csv

    with open(tmp_path / "summary.csv", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    from drive_sim.studies.schedules import COLUMNS

    assert [(r["share"], r["phase"]) for r in rows] == [("1", "together"), ("2", "together"), ("2", "staggered")]
    assert set(rows[0]) == set(COLUMNS) and (tmp_path / "schedules.png").stat().st_size > 10_000
    staggered = rows[2]
    # every frame has a camera reading IDs: fixed within the 12 frames
    assert float(staggered["rig_fix_rate"]) > 0.5 and float(staggered["time_to_first_fix_s"]) <= 0.5
    # 24x the charge at 1/2000 s: the long frames' centroids at least 2x less noisy
    # (shot noise alone would give sqrt(24) = 4.9x; the blur and the pixels' own floor less)
    assert float(staggered["noise_long_px"]) < 0.5 * float(staggered["noise_short_px"])
