"""``drive-sim consistency``: the Kalman stage's NEES and NIS averaged over Monte-Carlo
runs at every frame, against the chi^2 band for that many runs."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

def test_the_monte_carlo_band_is_the_chi2_band_of_a_mean():
    from drive_sim.studies.consistency import band

    lo, hi = band(25)  # Bar-Shalom's two-sided 95 % band, 3 dof, 25 runs: 2.12-4.03
    assert round(lo, 2) == 2.12 and round(hi, 2) == 4.03
    lo1, hi1 = band(1)  # one run: chi^2(3) itself, 0.216-9.35
    assert round(lo1, 3) == 0.216 and round(hi1, 2) == 9.35


def test_consistency_averages_over_runs_frame_by_frame(tmp_path, capsys):
    """Three seeds of a small truth-ID drive: per frame the runs that track, their mean
    NEES against the band for that many runs; the files; a bad --set in one line."""
    from drive_sim import cli
    import json

    small = tmp_path / "small.toml"
    small.write_text(f'base = "{ROOT / "scenarios" / "default.toml"}"\nname = "small"\n[camera]\nresolution_px = [900, 600]\n')
    out = tmp_path / "mc"
    assert cli.main(["consistency", str(small), "--runs", "3", "--frames", "12", "--set", 'positioning.ids="truth"',
                     "--out", str(out), "--quiet"]) == 0
    assert "NEES:" in capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    assert s["runs"] == 3 and s["frames"] == 12 and s["set"] == {"positioning.ids": "truth"}
    assert 5 <= s["nees"]["frames_judged"] <= 12  # tracked from the first fixes on, in every run
    fractions = (s["nees"]["fraction_in_band"], s["nees"]["fraction_above"], s["nees"]["fraction_below"])
    assert abs(sum(fractions) - 1.0) < 1e-12
    import csv

    with open(out / "frames.csv", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    judged = [r for r in rows if r["nees_average"]]
    assert all(r["nees_runs"] in ("2", "3") for r in judged)
    three = [r for r in judged if r["nees_runs"] == "3"]
    assert three and all(abs(float(r["nees_low"]) - 0.9001) < 1e-3 for r in three)  # chi2.ppf(.025, 9) / 3 = 2.700 / 3
    assert (out / "consistency.png").stat().st_size > 10_000
    assert cli.main(["consistency", str(small), "--runs", "2", "--set", "positioning.rig.nope=1"]) == 2
    assert "--set: positioning.rig.nope: no such scenario key" in capsys.readouterr().err
