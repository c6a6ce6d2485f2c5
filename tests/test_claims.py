"""Every judge of drive_sim.studies.claims on data with a known answer: for each, a small
summary it must judge "reproduced" and one it must judge "not reproduced", on both
algorithms it judges. The numbers are made up to sit clearly on one side of the rule;
where a case tests the edge of a rule, the comment says which edge.
"""

from __future__ import annotations

import math

import pytest

from drive_sim.studies import claims
from drive_sim.studies.claims import DETECTOR, PAPER, RIG, Sweeps

NAN = float("nan")
SOLVERS = ("paper_dlt", "paper_dlt_uncompensated", "rig", "rig_uncompensated")


def row(sweep, variant, value, solver, **columns) -> dict:
    """One summary row as ``read_summary`` gives it: a 10-frame point fixed everywhere
    at 5 cm unless ``columns`` say otherwise."""
    r = {"sweep": sweep, "variant": variant, "value": float(value), "solver": solver,
         "compensated": "no" if solver.endswith("uncompensated") or solver == "dlt" else "yes",
         "frames": 10.0, "fixes": 10.0, "fix_rate": 1.0, "mean_m": 0.05, "max_m": 0.1, "rmse_m": 0.06,
         "mean_abs_x_m": 0.005, "mean_abs_y_m": 0.05, "mean_abs_z_m": 0.005, "max_horizontal_m": 0.08,
         "max_abs_z_m": 0.02, "centroid_noise_px": 0.2, "detections": 100.0, "crlb_m": 0.03,
         "rmse_over_crlb": 2.0, "failures": ""}
    r.update(columns)
    return r


def curve(sweep, variant, solvers, values, **columns) -> list[dict]:
    """A row per value for each solver; a column given as a list is per value."""
    return [row(sweep, variant, v, s, **{k: (c[i] if isinstance(c, list) else c) for k, c in columns.items()})
            for s in solvers for i, v in enumerate(values)]


SPEEDS = [1.0, 50.0, 100.0]
EXACT, BIASED = "speedometer exact (Fig. 9)", "speedometer +10 % (Fig. 11)"
ROOM, RAISED = "static, 14 LEDs (Figs. 21-23)", "cam2 0.3 m higher (§5.2's one camera against two)"


def speed(exact_comp=None, exact_unc=None, biased_comp=None, biased_unc=None) -> Sweeps:
    """The speed sweep: both variants, each solver's columns as given (default 5 cm flat)."""
    rows = []
    for variant, comp, unc in ((EXACT, exact_comp, exact_unc), (BIASED, biased_comp, biased_unc)):
        rows += curve("speed", variant, ("paper_dlt", "rig"), SPEEDS, **(comp or {}))
        rows += curve("speed", variant, ("paper_dlt_uncompensated", "rig_uncompensated"), SPEEDS,
                      **(unc or {"mean_m": 0.5, "max_m": 0.9}))
    return Sweeps({"speed": rows})


def one_sweep(name, variant, values, comp, unc=None) -> Sweeps:
    rows = curve(name, variant, ("paper_dlt", "rig"), values, **comp)
    rows += curve(name, variant, ("paper_dlt_uncompensated", "rig_uncompensated"), values,
                  **(unc or {"mean_m": 0.5, "max_m": 0.9}))
    return Sweeps({name: rows})


def indoor(room: dict[str, dict], raised: dict[str, dict] | None = None, levels=range(14)) -> Sweeps:
    """The indoor sweep: per solver (dlt, paper_dlt, rig) its columns over the levels."""
    rows = [r for solver, cols in room.items() for r in curve("indoor", ROOM, (solver,), list(levels), **cols)]
    if raised:
        rows += [r for solver, cols in raised.items() for r in curve("indoor", RAISED, (solver,), [0, 1, 2, 3], **cols)]
    return Sweeps({"indoor": rows})


NO_FIX = {"fix_rate": 0.0, "fixes": 0.0, "mean_m": NAN, "max_m": NAN, "rmse_m": NAN, "failures": "degenerate:10"}
FOCALS = [20.0, 35.0, 50.0, 55.0, 70.0, 100.0]

# judge -> (data it must judge reproduced, data it must judge not reproduced)
CASES = {
    claims.judge_uncompensated_grows: (
        speed(exact_unc={"mean_m": [0.01, 0.1, 0.4], "max_m": [0.02, 0.2, 0.6]}),
        # the maximum grows but the mean only by 10 %: not "both increase"
        speed(exact_unc={"mean_m": [0.05, 0.05, 0.055], "max_m": [0.02, 0.2, 0.6]})),
    claims.judge_compensated_falls: (
        speed(exact_comp={"mean_m": [0.05, 0.04, 0.03], "max_m": [0.1, 0.08, 0.06]}),
        # the mean falls, the maximum rises: the sentence names both
        speed(exact_comp={"mean_m": [0.05, 0.04, 0.03], "max_m": [0.1, 0.11, 0.12]})),
    claims.judge_compensated_stable: (
        speed(biased_comp={"mean_m": [0.030, 0.031, 0.033], "max_m": [0.060, 0.066, 0.070]}),
        # 0.5 -> 3.8 cm: a speed error that grows with the speed
        speed(biased_comp={"mean_m": [0.005, 0.02, 0.038], "max_m": [0.06, 0.066, 0.07]})),
    claims.judge_always_better: (
        speed(exact_comp={"mean_m": 0.05}, exact_unc={"mean_m": 0.06}),
        # one point of one variant where compensation does not help
        speed(exact_comp={"mean_m": [0.05, 0.05, 0.07]}, exact_unc={"mean_m": 0.06})),
    claims.judge_distance: (
        one_sweep("distance", "100 km/h", [100.0], {"mean_abs_x_m": 0.0030, "mean_abs_y_m": 0.04},
                  {"mean_abs_x_m": 0.0033, "mean_abs_y_m": 0.40}),
        # X drops 3x with compensation (0.33 -> 0.11 cm): not "almost identical", though
        # the change is a tiny fraction of Y's
        one_sweep("distance", "100 km/h", [100.0], {"mean_abs_x_m": 0.0011, "mean_abs_y_m": 0.04},
                  {"mean_abs_x_m": 0.0033, "mean_abs_y_m": 0.40})),
    claims.judge_resolution: (
        one_sweep("resolution", "+10 %", [1, 4, 6, 8], {"mean_m": [0.08, 0.045, 0.040, 0.039]},
                  {"mean_m": [0.9, 0.6, 0.5, 0.48]}),
        # still halving from 6 to 8 MP: the performance improves beyond 6 MP
        one_sweep("resolution", "+10 %", [1, 4, 6, 8], {"mean_m": [0.08, 0.045, 0.040, 0.02]},
                  {"mean_m": [0.9, 0.6, 0.5, 0.48]})),
    claims.judge_exposure: (
        one_sweep("exposure", "+10 %", [1 / 2000, 1 / 125, 1 / 15], {"mean_m": [0.030, 0.031, 0.032],
                                                                     "max_m": [0.06, 0.062, 0.065]},
                  {"mean_m": [0.40, 0.45, 0.55]}),
        # x1.44 over the exposures: not "the same"
        one_sweep("exposure", "+10 %", [1 / 2000, 1 / 125, 1 / 15], {"mean_m": [0.0263, 0.030, 0.0378],
                                                                     "max_m": [0.06, 0.062, 0.065]},
                  {"mean_m": [0.40, 0.45, 0.55]})),
    claims.judge_focal: (
        one_sweep("focal", "+10 %", FOCALS, {"mean_m": [0.10, 0.06, 0.04, 0.041, 0.045, 0.046]},
                  {"mean_m": [0.9, 0.6, 0.4, 0.42, 0.5, 0.7]}),
        # best by far at 100 mm
        one_sweep("focal", "+10 %", FOCALS, {"mean_m": [0.10, 0.06, 0.04, 0.041, 0.03, 0.02]},
                  {"mean_m": [0.9, 0.6, 0.4, 0.42, 0.5, 0.7]})),
    claims.judge_blooming: (
        one_sweep("blooming", "+10 %", [0, 4, 8], {"mean_m": [0.030, 0.034, 0.040]}, {"mean_m": [0.40, 0.45, 0.52]}),
        # no change at all: the errors do not increase
        one_sweep("blooming", "+10 %", [0, 4, 8], {"mean_m": [0.0378, 0.0378, 0.0378]}, {"mean_m": [0.40, 0.45, 0.52]})),
    claims.judge_horizontal: (
        speed(exact_comp={"max_horizontal_m": [0.05, 0.06, 0.09]}, biased_comp={"max_horizontal_m": 0.07}),
        speed(exact_comp={"max_horizontal_m": [0.05, 0.06, 0.09]}, biased_comp={"max_horizontal_m": [0.07, 0.07, 0.12]})),
    claims.judge_vertical: (
        speed(biased_comp={"mean_abs_z_m": [0.01, 0.1, 0.15], "max_abs_z_m": [0.1, 1.0, 1.5]}),
        # 7.6 cm and 35 cm: the maximum is not 150 cm's size
        speed(biased_comp={"mean_abs_z_m": [0.01, 0.1, 0.0757], "max_abs_z_m": [0.1, 1.0, 0.354]})),
    claims.judge_indoor_accuracy: (
        indoor({"paper_dlt": {"mean_m": 0.2}, "rig": {"mean_m": 0.2}}),
        # every frame refused as degenerate
        indoor({"paper_dlt": NO_FIX, "rig": NO_FIX})),
    claims.judge_indoor_blooming: (
        indoor({s: {"mean_m": [0.01] * 8 + [0.05, 0.08, 0.3, 0.4, NAN, NAN],
                    "fix_rate": [1.0] * 12 + [0.0, 0.0]} for s in ("paper_dlt", "rig")}),
        # sub-0.1 mm at every level, lost at 12-13: it does not grow before the loss
        indoor({s: {"mean_m": [1e-5] * 12 + [NAN, NAN], "fix_rate": [1.0] * 12 + [0.0, 0.0]}
                for s in ("paper_dlt", "rig")})),
    claims.judge_one_camera: (
        indoor({"dlt": NO_FIX, "paper_dlt": NO_FIX, "rig": {}},
               raised={"dlt": NO_FIX, "paper_dlt": {"mean_m": 0.01}, "rig": {"mean_m": 0.001}}),
        # two cameras fail too: no contrast
        indoor({"dlt": NO_FIX, "paper_dlt": NO_FIX, "rig": {}},
               raised={"dlt": NO_FIX, "paper_dlt": NO_FIX, "rig": NO_FIX})),
    claims.judge_pixel_error: (
        indoor({"rig": {"centroid_noise_px": [0.1 + 0.02 * k for k in range(12)] + [NAN, NAN]}}),
        # 0.001 -> 0.01 px: ten times more, but below what a few frames' scatter gives
        indoor({"rig": {"centroid_noise_px": [0.001] * 11 + [0.01, NAN, NAN]}})),
    claims.judge_crlb: (
        speed(exact_comp={"rmse_over_crlb": [1.3, 1.2, 1.1]}),
        speed(exact_comp={"rmse_over_crlb": [1.3, 1.2, 5.0]})),
}


def ids(rmse_a: float, rmse_b: float, fix_rate: float) -> Sweeps:
    rows = [row("ids", "decoded IDs", 100.0, "rig", fix_rate=fix_rate),
            row("ids", "truth IDs (oracle)", 100.0, "rig")]
    paired = [{"sweep": "ids", "variant_a": "decoded IDs", "variant_b": "truth IDs (oracle)", "value": 100.0,
               "solver": "rig", "frames": 121.0, "both_fixed": 119.0, "rmse_a_m": rmse_a, "rmse_b_m": rmse_b,
               "mean_a_m": rmse_a, "mean_b_m": rmse_b, "max_a_m": 2 * rmse_a, "max_b_m": 2 * rmse_b}]
    return Sweeps({"ids": rows}, {"ids": paired})


CASES[claims.judge_ids] = (ids(0.0065, 0.0071, 0.983),
                           # 1.3x the truth run's RMSE on the same frames
                           ids(0.0092, 0.0071, 0.983))


def _algorithms(judge):
    claim = next(c for c in claims.CLAIMS if c.judge is judge)
    return claim.columns


@pytest.mark.parametrize("judge", list(CASES), ids=lambda j: j.__name__)
def test_judge_known_answers(judge):
    good, bad = CASES[judge]
    for algo in _algorithms(judge):
        assert judge(good, algo).verdict == claims.REPRODUCED, (algo.key, judge(good, algo))
        assert judge(bad, algo).verdict == claims.NOT_REPRODUCED, (algo.key, judge(bad, algo))


def test_every_judge_has_known_answers():
    assert {c.judge for c in claims.CLAIMS} == set(CASES)


def test_a_missing_sweep_is_not_run_and_not_judged():
    for c in claims.CLAIMS:
        for algo in c.columns:
            assert c.judge(Sweeps({}), algo) is None, c.number


def test_decoded_ids_judged_on_the_fix_rate_too():
    # as good on the frames both fixed, but 10 % of the decoded run's frames unfixed
    assert claims.judge_ids(ids(0.0065, 0.0071, 0.90), RIG).verdict == claims.NOT_REPRODUCED
    assert claims.judge_ids(Sweeps(ids(0.0065, 0.0071, 0.98).summaries), RIG).verdict == claims.NOT_APPLICABLE


def test_one_camera_that_positions_is_no_contrast():
    data = indoor({"dlt": NO_FIX, "paper_dlt": NO_FIX, "rig": {}},
                  raised={"dlt": {"mean_m": 0.02}, "paper_dlt": {"mean_m": 0.01}, "rig": {"mean_m": 0.001}})
    assert claims.judge_one_camera(data, PAPER).verdict == claims.NOT_REPRODUCED


def test_the_words_tolerance():
    # hand-computable: 20 % and 1 mm
    assert claims.grows(0.010, 0.012) and not claims.grows(0.010, 0.0119)
    assert not claims.grows(0.0001, 0.0009)  # nine times, but under a millimetre
    assert claims.falls(0.012, 0.010) and not claims.falls(0.010, 0.012)
    assert claims.same([0.030, 0.036]) and not claims.same([0.030, 0.0361])
    assert claims.same([1e-5, 5e-4])  # within a millimetre
    assert not claims.same([0.03, NAN]) and not claims.grows(NAN, 1.0)


def test_failures_counted_by_kind():
    rows = [{"failures": "degenerate:3 not_initialised:2"}, {"failures": ""}, {"failures": "degenerate:1"}]
    assert claims.failure_count(rows, "degenerate") == 4 and claims.failure_count(rows, "not_initialised") == 2
    assert claims.failure_count(rows, "generate") == 0 and claims.failure_count([], "degenerate") == 0


def test_claims_table_is_complete():
    paper = [c for c in claims.CLAIMS if c.origin == "paper"]
    assert len(paper) == 15 and len(claims.CLAIMS) == 17
    assert [c.number for c in claims.CLAIMS] == list(range(1, 18))
    for c in claims.CLAIMS:
        assert c.metric and c.rule and c.reading and c.sweeps, c.number
        assert bool(c.quote) == (c.origin == "paper"), c.number
    assert {a.key for c in claims.CLAIMS for a in c.columns} == {"paper", "rig", "detector"}
    assert DETECTOR in next(c for c in claims.CLAIMS if c.judge is claims.judge_pixel_error).columns


def test_quotes_are_the_papers_words():
    import re
    from pathlib import Path

    paper = Path(__file__).resolve().parents[2] / "shared" / "paper.txt"
    if not paper.exists():
        pytest.skip("the paper's text is not beside the checkout")

    def words(t):
        return re.sub(r"[\s$]+", " ", t).strip()

    text = words(paper.read_text(encoding="utf-8"))
    for c in claims.CLAIMS:
        for part in re.split(r"\[\.\.\.\]|\(§[^:]*: |\)$", c.quote):
            part = words(part).strip(" .,")
            if part:
                assert part in text, (c.number, part)


def test_sweep_variants_carry_the_names_the_claims_read():
    from drive_sim.studies import sweep

    for name, prefixes in (("speed", (claims.EXACT, claims.BIASED)), ("indoor", (claims.ROOM, claims.RAISED_ROOM)),
                           ("ids", (claims.DECODED, claims.TRUTH))):
        variants = {p.variant for p in sweep.spec(name).points(True)}
        for prefix in prefixes:
            assert sum(v.startswith(prefix) for v in variants) == 1, (name, prefix, variants)
    assert math.isclose(sweep.INDOOR_RAISED_M, 0.3)
