"""The paper's claims and the project's, each with the rule that judges it.

One table, ``CLAIMS``: for each claim the paper's sentence as printed (its mathematics as
plain text) with its section or figure, the metric, the rule, and why the rule is the
sentence's meaning. The rules were written from the sentences, not fitted to the data;
``tests/test_claims.py`` holds, for every judge, a small data set it must judge
"reproduced" and one it must judge "not reproduced".

A judge reads the sweeps' per-point summaries (``drive_sim.studies.sweep``: ``summary.csv``
rows as dicts, numbers as floats; ``paired.csv`` for the ``ids`` sweep) and returns a
``Judgement``: the verdict, our numbers, and notes that say why -- each note either
computed from the same data or marked as interpretation. It returns None when a sweep
it needs has not been run.

The paper's sentences are about its algorithm, the fused two-camera DLT with its
rolling-shutter compensation (``paper_dlt``, Eq. 18). Every claim of the paper is judged
twice: on that algorithm, and on the project's rig solver (``rig``: the same two
cameras, the same compensation, a solver that reaches the CRLB). The project's own
claims are judged on the rig solver alone.

Words of the paper read the same way in every rule (``TOLERANCE``, ``FLOOR_M``):
"the same", "stable", "almost identical": every value within 20 % of the others, or
within 1 mm; "increase", "decrease": a change of at least 20 % and at least 1 mm from
the first to the last value of the sweep.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

REPRODUCED, NOT_REPRODUCED, NOT_APPLICABLE = "reproduced", "not reproduced", "not applicable"

# A relative change below this is no change ("the same"); at least this is a change
# ("increase", "decrease"). A reading of the words, not a measured scatter.
TOLERANCE = 0.2
# An error change below this is no change at the paper's scale: its figures are in
# centimetres (street) and tenths of a metre (room) [m].
FLOOR_M = 0.001
# The same for centroid errors [px]: what a few frames' scatter gives (indoor: 3 frames
# per level).
FLOOR_PX = 0.02

# the sweeps' variants, by the start of their names (drive_sim.studies.sweep names them)
EXACT = "speedometer exact"  # Fig. 9
BIASED = "speedometer +10"  # Fig. 11 and Table 1's setting
ROOM = "static, 14 LEDs"  # §5's room as the paper gives it
RAISED_ROOM = "cam2 0.3 m higher"  # the same room, the second camera 0.3 m higher
DECODED, TRUTH = "decoded IDs", "truth IDs"  # the ids sweep's pair
STREET_SWEEPS = ("speed", "distance", "resolution", "exposure", "focal", "blooming")  # §4.3


@dataclass(frozen=True)
class Algorithm:
    """A column of the report: the solver judged and its uncompensated twin."""

    key: str
    label: str
    compensated: str
    uncompensated: str | None = None


PAPER = Algorithm("paper", "paper DLT", "paper_dlt", "paper_dlt_uncompensated")
RIG = Algorithm("rig", "rig solver", "rig", "rig_uncompensated")
# a claim about the detector: one verdict, the same for both solvers
DETECTOR = Algorithm("detector", "the detector (both solvers)", "rig")
COLUMNS = (PAPER, RIG)


@dataclass(frozen=True)
class Note:
    """Why a verdict fell as it did: computed from the data, or an interpretation."""

    text: str
    computed: bool = True


@dataclass(frozen=True)
class Judgement:
    verdict: str
    numbers: str
    notes: tuple[Note, ...] = ()


@dataclass(frozen=True)
class Sweeps:
    """What the judges read: per sweep its summary rows and (``ids``) its paired rows."""

    summaries: dict[str, list[dict]]
    paired: dict[str, list[dict]] = field(default_factory=dict)

    def __contains__(self, name: str) -> bool:
        return name in self.summaries

    def __getitem__(self, name: str) -> list[dict]:
        return self.summaries[name]


@dataclass(frozen=True)
class Claim:
    """One claim: the sentence, how it is measured and judged, and why so.

    number : its place in the report; origin : "paper" or "project"
    where : section or figure; quote : the sentence as printed (paper's claims)
    short : the claim in a few words (the report's table)
    metric : the numbers the rule reads; rule : the test, exactly as the judge does it
    reading : why this rule is the sentence's meaning
    differs : where the rule's form is not the obvious reading of the sentence, and why
    sweeps : the sweeps it needs; columns : the algorithms it is judged on
    judge : (Sweeps, Algorithm) -> Judgement, or None when a sweep is missing
    """

    number: int
    origin: str
    where: str
    quote: str
    short: str
    metric: str
    rule: str
    reading: str
    sweeps: tuple[str, ...]
    judge: Callable[[Sweeps, Algorithm], "Judgement | None"]
    columns: tuple[Algorithm, ...] = COLUMNS
    differs: str = ""


# --- reading the summaries ---------------------------------------------------------------

def find_variant(summary: list[dict], prefix: str) -> str | None:
    return next((r["variant"] for r in summary if r["variant"].startswith(prefix)), None)


def rows_of(summary, variant=None, solver=None) -> list[dict]:
    return [r for r in summary if (variant is None or r["variant"] == variant) and (solver is None or r["solver"] == solver)]


def series(summary, variant, solver, key) -> tuple[np.ndarray, np.ndarray]:
    """(values, ``key``) of ``solver`` in ``variant``, sorted by the swept value."""
    rows = sorted(rows_of(summary, variant, solver), key=lambda r: float(r["value"]))
    return np.array([float(r["value"]) for r in rows]), np.array([float(r[key]) for r in rows])


def value_at(summary, variant, solver, value, key) -> float:
    rows = [r for r in rows_of(summary, variant, solver) if float(r["value"]) == value]
    return float(rows[0][key]) if rows else float("nan")


def failure_count(rows, kind: str) -> int:
    """The frames of ``rows`` that failed as ``kind`` (the summary's "kind:n kind:n ..." column)."""
    counts = (item.rpartition(":") for r in rows for item in r["failures"].split())
    return sum(int(n) for k, _, n in counts if k == kind)


def open_sweep(data: "Sweeps", name: str, prefix: str | None = None) -> tuple[list[dict] | None, str | None]:
    """Sweep ``name``'s summary and the variant read in it: the first whose name starts
    with ``prefix`` (None: the sweep's first variant). (None, None) when the sweep has
    not run; (summary, None) when it has no such variant."""
    if name not in data:
        return None, None
    s = data[name]
    return s, (s[0]["variant"] if prefix is None else find_variant(s, prefix))


def _nearest(values, target: float) -> float:
    """The swept value nearest to ``target`` (the lower one on a tie)."""
    return float(min(sorted(values), key=lambda v: abs(v - target)))


def grows(a: float, b: float, floor: float = FLOOR_M) -> bool:
    """b is an increase over a: by TOLERANCE and by ``floor`` at least (NaN: no)."""
    return bool(np.isfinite(a) and np.isfinite(b) and b >= (1 + TOLERANCE) * a and b - a >= floor)


def falls(a: float, b: float, floor: float = FLOOR_M) -> bool:
    """b is a decrease from a (the mirror of ``grows``)."""
    return grows(b, a, floor)


def same(values, floor: float = FLOOR_M) -> bool:
    """Every value within TOLERANCE of the others, or all within ``floor`` (NaN: no)."""
    v = np.asarray(values, dtype=float)
    if not len(v) or not np.all(np.isfinite(v)):
        return False
    return bool(v.max() <= (1 + TOLERANCE) * v.min() or v.max() - v.min() < floor)


def positioned(row: dict) -> bool:
    """A point positions: a fix on most of its frames."""
    return float(row["fix_rate"]) > 0.5


def cm(x) -> str:
    """Metres as centimetres, 3 significant digits ("-" for NaN)."""
    x = float(x)
    return "-" if not np.isfinite(x) else f"{100 * x:.3g}"


def _ratio(x) -> str:
    x = float(x)
    return "-" if not np.isfinite(x) else f"{x:.3g}"


def _verdict(ok: bool) -> str:
    return REPRODUCED if ok else NOT_REPRODUCED


def _missing(summary, variant, *solvers) -> Judgement | None:
    """NOT_APPLICABLE when the variant or a solver has no rows (a sweep run without it)."""
    if variant is None:
        return Judgement(NOT_APPLICABLE, "the sweep has no such variant")
    absent = [s for s in solvers if s and not rows_of(summary, variant, s)]
    return Judgement(NOT_APPLICABLE, f"no rows of {', '.join(absent)} in {variant!r}") if absent else None


def _judged(data: Sweeps, name: str, prefix: str | None, *solvers) -> tuple[list[dict] | None, str | None,
                                                                            Judgement | None]:
    """What a judge reads: ``open_sweep``'s summary and variant, and ``_missing``'s
    NOT_APPLICABLE when the variant or one of ``solvers`` is absent (None for a sweep not
    run, or nothing missing). A judge returns the third when the first is None or the
    third is not."""
    s, v = open_sweep(data, name, prefix)
    return s, v, (None if s is None else _missing(s, v, *solvers))


def ends(summary, variant, solver, key) -> tuple[float, float, float, float]:
    x, y = series(summary, variant, solver, key)
    return x[0], x[-1], y[0], y[-1]


def _bias_note(summary, variant, algo: Algorithm) -> tuple[Note, ...]:
    """Is the error the pixels' (RMSE within a few times the CRLB) or something else?"""
    x, r = series(summary, variant, algo.compensated, "rmse_over_crlb")
    if not len(r) or not np.any(np.isfinite(r)):
        return ()
    notes = [Note(f"{algo.compensated}'s RMSE/CRLB {_ratio(np.nanmin(r))}-{_ratio(np.nanmax(r))} over the sweep")]
    if np.nanmax(r) > CRLB_RATIO[1]:
        why = ("the paper DLT's conditioning: its 12 unknowns are poorly determined by nearly coplanar effective points "
               "(the lamps at one height, the cameras 0.3 m apart in height), so small centroid errors move its fix by "
               "decimetres to metres" if algo is PAPER else
               "the +10 % speedometer's: a speed error moves each lamp by 0.1 v times the time it is read after row 0, "
               "which no pixel count, exposure, lens or halo changes")
        notes.append(Note(f"above {CRLB_RATIO[1]:g}, the error is not the centroid noise but {why}", computed=False))
    return tuple(notes)


# --- the judges ----------------------------------------------------------------------

def _speed_trend(data: Sweeps, solver: str | None, variant_prefix: str, test) -> "Judgement | None":
    s, v, missing = _judged(data, "speed", variant_prefix, solver)
    if s is None or missing is not None:
        return missing
    lo, hi, m0, m1 = ends(s, v, solver, "mean_m")
    _, _, x0, x1 = ends(s, v, solver, "max_m")
    ok = test(m0, m1) and test(x0, x1)
    return Judgement(_verdict(ok), f"{solver}: mean {cm(m0)} -> {cm(m1)} cm, max {cm(x0)} -> {cm(x1)} cm from "
                                   f"{lo:g} to {hi:g} km/h ({v})")


def judge_uncompensated_grows(data: Sweeps, algo: Algorithm):
    return _speed_trend(data, algo.uncompensated, EXACT, grows)


def judge_compensated_falls(data: Sweeps, algo: Algorithm):
    j = _speed_trend(data, algo.compensated, EXACT, falls)
    if j is None or j.verdict == NOT_APPLICABLE:
        return j
    s, v = open_sweep(data, "speed", EXACT)
    _, _, b0, b1 = ends(s, v, algo.compensated, "crlb_m")
    _, r = series(s, v, algo.compensated, "rmse_over_crlb")
    notes = [Note(f"the CRLB of the frames it fixed: {cm(b0)} -> {cm(b1)} cm; its RMSE/CRLB {_ratio(np.nanmin(r))}-"
                  f"{_ratio(np.nanmax(r))}")]
    if falls(b0, b1):
        notes.append(Note("the bound falls with the speed: the rows of one frame are read along a longer stretch of "
                          "road, a wider baseline for the same lamps (the paper's reason is nearer lamps, Fig. 10)",
                          computed=False))
    return Judgement(j.verdict, j.numbers, tuple(notes))


def judge_compensated_stable(data: Sweeps, algo: Algorithm):
    solver = algo.compensated
    s, v, missing = _judged(data, "speed", BIASED, solver)
    if s is None or missing is not None:
        return missing
    x, mean = series(s, v, solver, "mean_m")
    _, mx = series(s, v, solver, "max_m")
    ok = same(mean) and same(mx)
    numbers = (f"{solver}: mean {cm(np.nanmin(mean))}-{cm(np.nanmax(mean))} cm, max {cm(np.nanmin(mx))}-"
               f"{cm(np.nanmax(mx))} cm over {x[0]:g}-{x[-1]:g} km/h ({v})")
    notes = []
    exact = find_variant(s, EXACT)
    if exact is not None and rows_of(s, exact, solver):
        added = [value_at(s, v, solver, val, "mean_m") - value_at(s, exact, solver, val, "mean_m") for val in (x[0], x[-1])]
        notes.append(Note(f"the 10 % speed error adds {cm(added[0])} cm to the mean at {x[0]:g} km/h and "
                          f"{cm(added[1])} cm at {x[-1]:g} km/h (against the exact speedometer)"))
        notes.append(Note("a speed error of 0.1 v moves a lamp read t after row 0 by 0.1 v t (at 100 km/h and "
                          "t = 14-30 ms: 4-8 cm): it grows with v for any solver that takes the speed as given",
                          computed=False))
    return Judgement(_verdict(ok), numbers, tuple(notes))


def judge_always_better(data: Sweeps, algo: Algorithm):
    names = [n for n in STREET_SWEEPS if n in data]
    if not names:
        return None
    total, worse = 0, []
    for name in names:
        s = data[name]
        for r in rows_of(s, solver=algo.compensated):
            other = [q for q in rows_of(s, r["variant"], algo.uncompensated) if q["value"] == r["value"]]
            if other:
                total += 1
                if not float(r["mean_m"]) < float(other[0]["mean_m"]):
                    several = len({q["variant"] for q in s}) > 1
                    worse.append(f"{name} {float(r['value']):g}" + (f" ({r['variant']})" if several else ""))
    if not total:
        return Judgement(NOT_APPLICABLE, f"no point with both {algo.compensated} and {algo.uncompensated}")
    numbers = f"over {', '.join(names)}: compensated mean below uncompensated at {total - len(worse)} of {total} points"
    if worse:
        numbers += f" (not at {', '.join(worse[:6])}{', ...' if len(worse) > 6 else ''})"
    return Judgement(_verdict(not worse), numbers)


VERY_SMALL = 0.2  # "very small compared to": at most a fifth
BIG_DIFFERENCE = 0.5  # "a big difference": at least halved


def judge_distance(data: Sweeps, algo: Algorithm):
    s, v, missing = _judged(data, "distance", None, algo.compensated, algo.uncompensated)
    if s is None or missing is not None:
        return missing
    unc, comp = rows_of(s, v, algo.uncompensated)[0], rows_of(s, v, algo.compensated)[0]
    x_u, y_u, x_c, y_c = (float(unc["mean_abs_x_m"]), float(unc["mean_abs_y_m"]),
                          float(comp["mean_abs_x_m"]), float(comp["mean_abs_y_m"]))
    x_small = x_u <= VERY_SMALL * y_u and x_c <= VERY_SMALL * y_c
    x_same = same([x_u, x_c])
    y_big = y_c <= BIG_DIFFERENCE * y_u
    parts = [f"X {'very small' if x_small else 'not very small'} next to Y",
             f"X {'almost identical' if x_same else 'not the same'} with and without compensation",
             f"Y {'at least halved' if y_big else 'not halved'} by compensation"]
    return Judgement(_verdict(x_small and x_same and y_big),
                     f"{algo.label} mean |x| / |y|: {cm(x_u)} / {cm(y_u)} cm without compensation, {cm(x_c)} / "
                     f"{cm(y_c)} cm with (X x{_ratio(x_c / x_u) if x_u > 0 else '-'}): " + "; ".join(parts))


def _both_versions(data: Sweeps, name: str, algo: Algorithm, test, notes) -> "Judgement | None":
    """A claim of sweep ``name`` (its first variant) that holds with and without
    compensation: ``test(summary, variant, solver) -> (holds, numbers)`` for each of
    ``algo``'s two solvers, reproduced when it holds for both; ``notes(summary, variant,
    algo)`` says why."""
    s, v, missing = _judged(data, name, None, algo.compensated, algo.uncompensated)
    if s is None or missing is not None:
        return missing
    results = [test(s, v, solver) for solver in (algo.compensated, algo.uncompensated)]
    return Judgement(_verdict(all(ok for ok, _ in results)), "; ".join(part for _, part in results), notes(s, v, algo))


def _resolution_test(s, v, solver) -> tuple[bool, str]:
    x, y = series(s, v, solver, "mean_m")
    at = dict(zip(x.tolist(), y.tolist()))
    six = _nearest(at, 6.0)
    lo, hi = min(at), max(at)
    degraded = grows(at[six], at[lo])  # worse at the lowest resolution than at 6 MP
    little_gain = not falls(at[six], at[hi])  # and not much better beyond 6 MP
    return degraded and little_gain, (f"{solver} mean {cm(at[lo])} / {cm(at[six])} / {cm(at[hi])} cm at "
                                      f"{lo:g} / {six:g} / {hi:g} MP")


def judge_resolution(data: Sweeps, algo: Algorithm):
    return _both_versions(data, "resolution", algo, _resolution_test, _bias_note)


SLIGHT = 2.0  # "slightly", "not high": less than doubling


def judge_exposure(data: Sweeps, algo: Algorithm):
    s, v, missing = _judged(data, "exposure", None, algo.compensated, algo.uncompensated)
    if s is None or missing is not None:
        return missing
    x, mean = series(s, v, algo.compensated, "mean_m")
    _, mx = series(s, v, algo.compensated, "max_m")
    _, _, u0, u1 = ends(s, v, algo.uncompensated, "mean_m")
    comp_same = same(mean) and same(mx)
    unc_slight = grows(u0, u1) and u1 < SLIGHT * u0
    return Judgement(_verdict(comp_same and unc_slight), (
        f"{algo.compensated}: mean {cm(np.nanmin(mean))}-{cm(np.nanmax(mean))} cm (x{_ratio(np.nanmax(mean) / np.nanmin(mean))}), "
        f"max {cm(np.nanmin(mx))}-{cm(np.nanmax(mx))} cm (x{_ratio(np.nanmax(mx) / np.nanmin(mx))}) over "
        f"1/{1 / x[0]:.0f}-1/{1 / x[-1]:.0f} s; {algo.uncompensated}: mean {cm(u0)} -> {cm(u1)} cm"),
        _bias_note(s, v, algo))


def _focal_test(s, v, solver) -> tuple[bool, str]:
    x, y = series(s, v, solver, "mean_m")
    at = dict(zip(x.tolist(), y.tolist()))
    fifty = _nearest(at, 50.0)
    in_band = [at[f] for f in at if 50.0 <= f <= 55.0] or [at[fifty]]
    best_band = float(np.nanmin(in_band))
    best = float(np.nanmin(y))
    best_at = float(x[int(np.nanargmin(y))])
    falls_to_50 = falls(at[min(at)], at[fifty])
    band_best = best_band <= (1 + TOLERANCE) * best
    return falls_to_50 and band_best, (f"{solver} mean {cm(at[min(at)])} cm at {min(at):g} mm, {cm(best_band)} cm at "
                                       f"50-55 mm, lowest {cm(best)} cm at {best_at:g} mm")


def _focal_notes(s, v, algo: Algorithm) -> tuple[Note, ...]:
    x, b = series(s, v, algo.compensated, "crlb_m")
    return (Note(f"{algo.compensated}'s CRLB {cm(b[0])} cm at {x[0]:g} mm, {cm(b[-1])} cm at {x[-1]:g} mm"),
            *_bias_note(s, v, algo))


def judge_focal(data: Sweeps, algo: Algorithm):
    return _both_versions(data, "focal", algo, _focal_test, _focal_notes)


def _blooming_test(s, v, solver) -> tuple[bool, str]:
    lo, hi, e0, e1 = ends(s, v, solver, "mean_m")
    return grows(e0, e1) and e1 < SLIGHT * e0, f"{solver} mean {cm(e0)} cm at level {lo:g}, {cm(e1)} cm at level {hi:g}"


def _blooming_notes(s, v, algo: Algorithm) -> tuple[Note, ...]:
    _, _, n0, n1 = ends(s, v, algo.compensated, "centroid_noise_px")
    _, _, b0, b1 = ends(s, v, algo.compensated, "crlb_m")
    return (Note(f"the measured centroid error {n0:.2f} -> {n1:.2f} px, the CRLB {cm(b0)} -> {cm(b1)} cm"),
            *_bias_note(s, v, algo))


def judge_blooming(data: Sweeps, algo: Algorithm):
    return _both_versions(data, "blooming", algo, _blooming_test, _blooming_notes)


HORIZONTAL_MAX_M = 0.10  # §6: "less than 10 cm"


def judge_horizontal(data: Sweeps, algo: Algorithm):
    names = [n for n in STREET_SWEEPS if n in data]
    if not names:
        return None
    worst, where = -1.0, ""
    for n in names:
        for r in rows_of(data[n], solver=algo.compensated):
            val = float(r["max_horizontal_m"])
            if np.isfinite(val) and val > worst:
                worst, where = val, f"{n} {float(r['value']):g}"
    if worst < 0:
        return Judgement(NOT_APPLICABLE, f"{algo.compensated} fixed no frame")
    return Judgement(_verdict(worst < HORIZONTAL_MAX_M),
                     f"{algo.compensated}: largest horizontal error {cm(worst)} cm ({where}) over {', '.join(names)}")


VERTICAL_M = (0.15, 1.50)  # §6: mean and maximum vertical error
FACTOR = 2.0  # a number "reproduced": within a factor 2 of the paper's


def judge_vertical(data: Sweeps, algo: Algorithm):
    s, v, missing = _judged(data, "speed", BIASED, algo.compensated)
    if s is None or missing is not None:
        return missing
    x, _ = series(s, v, algo.compensated, "mean_m")
    normal = _nearest(x, 100.0)  # Table 1: 100 km/h
    z_mean, z_max = value_at(s, v, algo.compensated, normal, "mean_abs_z_m"), value_at(s, v, algo.compensated, normal, "max_abs_z_m")
    ok = all(paper / FACTOR <= ours <= paper * FACTOR for ours, paper in zip((z_mean, z_max), VERTICAL_M))
    return Judgement(_verdict(ok), f"{algo.compensated} at {normal:g} km/h, speedometer +10 %: mean |z| {cm(z_mean)} cm "
                                   f"(paper 15), max |z| {cm(z_max)} cm (paper 150)")


LOW_LEVELS = 3  # 1/32000-1/2500 s: levels 0-3 (level 4 is 1/2160 s)
ROOM_M = 0.5  # §5's "below 0.5 m"
ROOM_SIZE_M = 5.0  # larger than the room: its LEDs span 3.6 x 0.6 m under a 2.5 m ceiling


def _levels(s, variant, solver) -> str:
    rows = sorted(rows_of(s, variant, solver), key=lambda q: float(q["value"]))
    return ", ".join(f"k={float(q['value']):g}: " + (f"{cm(q['mean_m'])} cm" if positioned(q) else "no fix")
                     + (f" ({q['failures']})" if q["failures"] else "") for q in rows)


def judge_indoor_accuracy(data: Sweeps, algo: Algorithm):
    s, v, missing = _judged(data, "indoor", ROOM, algo.compensated)
    if s is None or missing is not None:
        return missing
    low = [q for q in rows_of(s, v, algo.compensated) if float(q["value"]) <= LOW_LEVELS]
    ok = bool(low) and all(positioned(q) and float(q["mean_m"]) < ROOM_M for q in low)
    notes = ()
    degenerate = failure_count(low, "degenerate")
    if degenerate:
        notes = (Note(f"{degenerate} of {sum(int(q['frames']) for q in low)} frames at k <= {LOW_LEVELS} refused as "
                      "degenerate"),
                 Note("every LED at one height and both cameras at another make every effective point of Eq. 18 "
                      "coplanar: a 12-unknown DLT has no unique solution there (DESIGN.md)", computed=False))
    return Judgement(_verdict(ok), f"{algo.compensated} {_levels(s, v, algo.compensated)}", notes)


DRASTIC = 2.0  # "drastically increased": at least doubled


def judge_indoor_blooming(data: Sweeps, algo: Algorithm):
    s, v, missing = _judged(data, "indoor", ROOM, algo.compensated)
    if s is None or missing is not None:
        return missing
    rows = {float(q["value"]): q for q in rows_of(s, v, algo.compensated)}
    need = [0.0, 8.0]
    above = [k for k in (9.0, 10.0, 11.0) if k in rows]
    gone = [k for k in (12.0, 13.0) if k in rows]
    if any(k not in rows for k in need) or not above or not gone:
        return Judgement(NOT_APPLICABLE, f"needs levels 0, 8, one of 9-11 and 12 or 13; has "
                                         f"{', '.join(f'{k:g}' for k in sorted(rows))}")

    def err(k):
        return float(rows[k]["mean_m"]) if positioned(rows[k]) else float("nan")

    grew = grows(err(0.0), err(8.0))
    finite = [e for e in (err(k) for k in above) if np.isfinite(e)]
    worst_above = max(finite) if finite else float("nan")
    drastic = bool(np.isfinite(worst_above) and worst_above >= DRASTIC * err(8.0) and worst_above - err(8.0) >= FLOOR_M)
    unable = all(not positioned(rows[k]) or float(rows[k]["mean_m"]) > ROOM_M for k in gone)
    parts = [f"0 -> 8: {'grows' if grew else 'does not grow'}",
             f"above 8: {'at least doubles' if drastic else 'does not double'}",
             f"at {' and '.join(f'{k:g}' for k in gone)}: {'no position' if unable else 'positions'}"]
    notes = []
    if not grew or not drastic:
        noise = series(s, v, algo.compensated, "centroid_noise_px")[1]
        if np.any(np.isfinite(noise)):
            notes.append(Note(f"the measured centroid error stays at {np.nanmin(noise):.2f}-{np.nanmax(noise):.2f} px "
                              "over the levels with detections (claim 15)"))
        notes.append(Note("the renderer's halo is symmetric about each LED, so the weighted centroids stay where they "
                          "were until saturated discs merge", computed=False))
    return Judgement(_verdict(grew and drastic and unable), f"{algo.compensated} {_levels(s, v, algo.compensated)} -- "
                     + "; ".join(parts), tuple(notes))


def judge_one_camera(data: Sweeps, algo: Algorithm):
    s, v, missing = _judged(data, "indoor", RAISED_ROOM, "dlt", algo.compensated)
    if s is None or missing is not None:
        return missing
    low = sorted((q for q in rows_of(s, v) if float(q["value"]) <= LOW_LEVELS), key=lambda q: float(q["value"]))
    one = [q for q in low if q["solver"] == "dlt"]
    two = [q for q in low if q["solver"] == algo.compensated]
    one_fails = bool(one) and all(not positioned(q) or float(q["mean_m"]) > ROOM_SIZE_M for q in one)
    two_succeed = bool(two) and all(positioned(q) and float(q["mean_m"]) < ROOM_M for q in two)
    numbers = (f"{v}, k <= {LOW_LEVELS}: one camera (single-camera DLT) {_levels(s, v, 'dlt')}; two cameras "
               f"({algo.compensated}) {_levels(s, v, algo.compensated)}")
    notes = []
    paper_room = find_variant(s, ROOM)
    if paper_room is not None:
        both = [q for q in rows_of(s, paper_room) if float(q["value"]) <= LOW_LEVELS and q["solver"] in ("dlt", algo.compensated)]
        fixed = {sol: sum(positioned(q) for q in both if q["solver"] == sol) for sol in ("dlt", algo.compensated)}
        notes.append(Note(f"in the paper's room (both cameras at one height) at k <= {LOW_LEVELS}: the single-camera DLT "
                          f"positions at {fixed['dlt']} levels, {algo.compensated} at {fixed[algo.compensated]}"))
    return Judgement(_verdict(one_fails and two_succeed), numbers, tuple(notes))


def judge_pixel_error(data: Sweeps, algo: Algorithm):
    s, v, missing = _judged(data, "indoor", ROOM, algo.compensated)
    if s is None or missing is not None:
        return missing
    x, noise = series(s, v, algo.compensated, "centroid_noise_px")
    seen = np.isfinite(noise)
    numbers = "measured centroid error " + ", ".join(
        f"k={k:g}: {n:.3f} px" if np.isfinite(n) else f"k={k:g}: no lamp detected" for k, n in zip(x, noise))
    if seen.sum() < 2:
        return Judgement(NOT_APPLICABLE, numbers + " (fewer than two levels with detections)")
    first, last = noise[seen][0], noise[seen][-1]
    notes = ()
    if not grows(first, last, FLOOR_PX):
        notes = (Note("the renderer's halo is symmetric about the lamp, so it leaves the centroid where it was; the "
                      "paper measured the scatter of real images", computed=False),)
    return Judgement(_verdict(grows(first, last, FLOOR_PX)), numbers, notes)


CRLB_RATIO = (0.5, 3.0)  # "within a few times the bound", and not far below it


def judge_crlb(data: Sweeps, algo: Algorithm):
    s, v, missing = _judged(data, "speed", EXACT, algo.compensated)
    if s is None or missing is not None:
        return missing
    x, ratios = series(s, v, algo.compensated, "rmse_over_crlb")
    ok = bool(np.all((ratios > CRLB_RATIO[0]) & (ratios < CRLB_RATIO[1])))
    return Judgement(_verdict(ok), f"{algo.compensated} RMSE/CRLB {', '.join(_ratio(r) for r in ratios)} at "
                                   f"{', '.join(f'{k:g}' for k in x)} km/h, exact speedometer")


IDS_RMSE_RATIO = 1.2  # decoded within 20 % of truth (the bound the ID decoder was accepted on)
IDS_FIX_RATE = 0.95


def judge_ids(data: Sweeps, algo: Algorithm):
    if "ids" not in data:
        return None
    s = data["ids"]
    pairs = [p for p in data.paired.get("ids", []) if p["solver"] == algo.compensated]
    dec, tru = find_variant(s, DECODED), find_variant(s, TRUTH)
    if (missing := _missing(s, dec, algo.compensated) or _missing(s, tru, algo.compensated)) is not None:
        return missing
    if not pairs:
        return Judgement(NOT_APPLICABLE, "no paired.csv: the frames both runs fixed are not known")
    parts, ok = [], True
    for p in sorted(pairs, key=lambda q: float(q["value"])):
        fix = value_at(s, dec, algo.compensated, float(p["value"]), "fix_rate")
        ratio = float(p["rmse_a_m"]) / float(p["rmse_b_m"])
        ok &= bool(ratio <= IDS_RMSE_RATIO and fix >= IDS_FIX_RATE)
        parts.append(f"{float(p['value']):g} km/h: on the {int(p['both_fixed'])} of {int(p['frames'])} frames both "
                     f"fixed, RMSE {cm(p['rmse_a_m'])} cm decoded, {cm(p['rmse_b_m'])} cm truth (x{ratio:.2f}); "
                     f"decoded fix rate {100 * fix:.1f} %")
    return Judgement(_verdict(ok), "; ".join(parts))


# --- the table ---------------------------------------------------------------------------

_MEAN_MAX = "the mean and the maximum error over the drive (0-100 m, a fix every 0.1 m) at each speed"

CLAIMS: tuple[Claim, ...] = (
    Claim(1, "paper", "§4.3.1, Fig. 9",
          "Fig. 9 shows that the average and maximum error of the proposed algorithm without compensation increase "
          "when the vehicle speed increases.",
          "without compensation the mean and maximum error grow with the speed",
          f"{_MEAN_MAX}, without compensation, exact speedometer (Fig. 9: speedometer error 0 %)",
          "mean and max at the highest speed each at least 20 % and 1 mm above those at the lowest",
          "\"increase when the speed increases\": larger at the top of the range than at its bottom, for both "
          "statistics the sentence names", ("speed",), judge_uncompensated_grows),
    Claim(2, "paper", "§4.3.1, Fig. 9",
          "More specifically, the average and maximum error with compensation decrease when the vehicle speed increases.",
          "with compensation and an exact speedometer the mean and maximum error fall as the speed grows",
          f"{_MEAN_MAX}, with compensation, exact speedometer",
          "mean and max at the highest speed each at least 20 % and 1 mm below those at the lowest",
          "\"decrease when the speed increases\", for both statistics the sentence names",
          ("speed",), judge_compensated_falls),
    Claim(3, "paper", "§4.3.1, Fig. 11; §6",
          "Fig. 11 shows that with 10% error in the vehicle speed, the average and maximum error of the algorithm "
          "with compensation remain stable as the vehicle speed increases.",
          "with a 10 % speedometer error the compensated mean and maximum error stay stable over the speeds",
          f"{_MEAN_MAX}, with compensation, speedometer 10 % high",
          "over all speeds the mean values within 20 % (or 1 mm) of each other, and the max values likewise",
          "\"remain stable as the speed increases\": no speed gives a clearly different error; §6 repeats it "
          "(\"keeps the error stable regardless of the speed\")", ("speed",), judge_compensated_stable),
    Claim(4, "paper", "§6",
          "However, in all of the cases, the positioning accuracy with the proposed compensation is always higher "
          "than that without compensation.",
          "with compensation the accuracy is always higher than without",
          "the mean error with and without compensation at every point of the §4.3 sweeps (speed in both "
          "speedometer variants, distance, resolution, exposure, focal length, blooming)",
          "the compensated mean below the uncompensated mean at every point",
          "\"in all of the cases ... always higher\": no exception; accuracy as the mean error, the figures' first "
          "statistic", STREET_SWEEPS, judge_always_better),
    Claim(5, "paper", "§4.3.2, Fig. 12",
          "Both figures show that the errors on the X axis, which is the axis defining the position of vehicle from "
          "the left side to the right side of the road, are very small compared to those in the Y axis, [...]. "
          "Also, the errors on the X axis are almost identical with and without compensation. However, the "
          "compensation makes a big difference in the errors on the Y axis",
          "X errors are very small next to Y errors and almost identical with and without compensation; "
          "compensation makes a big difference in Y",
          "the mean |x| and |y| error along 0-100 m (a fix every 0.05 m), 100 km/h, speedometer 10 % high, "
          "with and without compensation",
          "mean |x| at most a fifth of mean |y|, with and without compensation; the two mean |x| within 20 % (or "
          "1 mm) of each other; compensated mean |y| at most half the uncompensated",
          "\"both figures\": X small in each; \"almost identical\": X against X, the tolerance of \"the same\"; "
          "\"very small\" and \"a big difference\" as a fifth and a halving", ("distance",), judge_distance,
          differs="\"very small\" is read as at most a fifth and \"a big difference\" as at least a halving: the "
                  "sentence gives no number."),
    Claim(6, "paper", "§4.3.3, Fig. 13",
          "As one can expect, the positioning accuracy of the proposed algorithm is degraded when low-resolution "
          "sensors are used. [...] The proposed algorithms, with and without the rolling shutter artifact "
          "compensation, achieve decent performance at sensor resolutions of 4 to 6 megapixels. Also, the "
          "performance does not improve much beyond a sensor resolution of 6 megapixels.",
          "accuracy degrades at low resolution; decent at 4-6 MP; little gain beyond 6 MP",
          "the mean error at the lowest resolution, at 6 MP and at the highest (8 MP), with and without compensation, "
          "speedometer 10 % high",
          "for both versions: the mean at the lowest resolution at least 20 % and 1 mm above the mean at 6 MP, and the "
          "mean at the highest resolution not 20 % (and 1 mm) below it",
          "\"degraded at low resolution\" is an increase towards the low end; \"does not improve much beyond 6 MP\" is "
          "no decrease beyond it; \"with and without compensation\" names both versions",
          ("resolution",), judge_resolution,
          differs="\"decent performance at 4 to 6 megapixels\" is not judged: the sentence gives no level. 6 MP is "
                  "the swept value nearest to 6 (quick sweeps: 4 MP)."),
    Claim(7, "paper", "§4.3.4, Fig. 15; §6",
          "The error of the proposed algorithm without compensation can be seen to slightly increase when the motion "
          "blur increases, that is, when the exposure time increases. However, the average and maximum error of the "
          "proposed positioning algorithm with compensation remain the same when the exposure time increases.",
          "without compensation the error rises slightly with the exposure; with compensation mean and maximum stay "
          "the same",
          "the mean and maximum error at each exposure (1/2000-1/15 s), speedometer 10 % high, with compensation; the "
          "uncompensated mean at the shortest and longest exposure",
          "compensated: mean values within 20 % (or 1 mm) of each other, max values likewise; uncompensated: the mean "
          "at the longest exposure at least 20 % and 1 mm above the shortest, and less than double it",
          "\"remain the same\" is the tolerance of \"the same\" for both statistics named; \"slightly increase\" is an "
          "increase that does not double", ("exposure",), judge_exposure,
          differs="\"slightly\" is read as less than doubling: the sentence gives no number."),
    Claim(8, "paper", "§6; §4.3.5, Fig. 17",
          "The simulation results show that the proposed positioning algorithm, with and without compensation, do its "
          "best at the focal length of 50 mm to 55 mm of the lens. (§4.3.5: Both errors with and without compensation "
          "can be seen to decrease when the focal length increases from 20 mm to 50 mm [...])",
          "the best focal length is 50-55 mm, with and without compensation",
          "the mean error at each focal length (20-100 mm), speedometer 10 % high, with and without compensation",
          "for both versions: the mean at 50 mm at least 20 % and 1 mm below the mean at 20 mm, and the lowest mean in "
          "50-55 mm within 20 % of the lowest mean at any focal length",
          "\"do its best at 50-55 mm\": no focal length does clearly better than 50-55 mm, and the error falls from "
          "20 mm to there (§4.3.5)", ("focal",), judge_focal,
          differs="\"its best at 50-55 mm\" allows another focal length within 20 % of it: the obvious reading (the "
                  "minimum exactly at 50 or 55 mm) would let the scatter between neighbouring points decide, and the "
                  "paper itself calls the compensated mean \"steady\" from 55 to 100 mm (§4.3.5)."),
    Claim(9, "paper", "§4.3.6, Fig. 19; §6",
          "It can be seen that the errors increase when the level of the blooming effect increases. [...] However, "
          "the impact of the blooming effect is not high",
          "the error grows with blooming, but not much",
          "the mean error at blooming levels 0-8, speedometer 10 % high, with and without compensation",
          "for both versions: the mean at the highest level at least 20 % and 1 mm above level 0's, and less than "
          "double it",
          "\"the errors increase\" (both versions, Fig. 19) and \"not high\": an increase that does not double",
          ("blooming",), judge_blooming,
          differs="\"not high\" is read as less than doubling: the sentence gives no number."),
    Claim(10, "paper", "§6",
          "Although the accuracy of the proposed system varies depending on system parameters, the maximum "
          "horizontal error is less than 10 cm in any cases of the simulation.",
          "the maximum horizontal error is below 10 cm in every simulated case",
          "the largest horizontal error (x, y) of any frame at any point of the §4.3 sweeps, with compensation",
          "below 10 cm", "\"in any cases\": the largest over every point; \"the proposed system\" is the compensated "
          "one", STREET_SWEEPS, judge_horizontal),
    Claim(11, "paper", "§6",
          "And with normal setting, the average and maximum vertical errors are 15 cm and 150 cm, respectively.",
          "at the normal setting the mean and maximum vertical errors are 15 cm and 150 cm",
          "mean and max |z| at Table 1's setting (100 km/h, speedometer 10 % high), with compensation",
          "mean |z| in 7.5-30 cm and max |z| in 75-300 cm (each within a factor 2 of the paper's)",
          "a reported number is reproduced when ours is of its size: within a factor 2", ("speed",), judge_vertical,
          differs="\"are 15 cm and 150 cm\" is read as within a factor 2: two simulators cannot share the noise "
                  "realisation a maximum depends on."),
    Claim(12, "paper", "§5.2, Fig. 23",
          "It can be seen in Fig. 23 that at low levels of blooming effect, the proposed algorithm achieved high "
          "positioning accuracies, which were below 0.5 m. [...] the exposure time of the camera can be set from "
          "1/32000 s to 1/2500 s to obtain the positioning accuracies of less than 0.5 m.",
          "indoors the two-camera algorithm positions below 0.5 m at low blooming levels (1/32000-1/2500 s)",
          "per blooming level k <= 3 (1/32000-1/4200 s; level 4 is 1/2160 s) of §5's room: the fix rate and the mean "
          "error over the frames fixed",
          "at every level k <= 3: a fix on most frames and a mean below 0.5 m",
          "\"below 0.5 m\" at the exposures the paper names; a level positions when most of its frames are fixed",
          ("indoor",), judge_indoor_accuracy),
    Claim(13, "paper", "§5.2, Fig. 23",
          "The positioning errors increased when the blooming effect increased. Especially, the positioning errors "
          "drastically increased above level 8 of blooming effect. At the level 12 and 13 of blooming effect, the "
          "camera position was unable to be determined",
          "indoors the error grows with blooming, drastically above level 8, with no position at 12-13",
          "the fix rate and the mean error per blooming level of §5's room",
          "the mean at level 8 at least 20 % and 1 mm above level 0's; the largest mean at levels 9-11 at least "
          "double level 8's (and 1 mm above it); at levels 12 and 13 no fix on most frames, or a mean above 0.5 m",
          "\"increased\" from level 0 to 8, \"drastically above level 8\" as at least doubling, \"unable to be "
          "determined\" as no fix or an error beyond the accuracy the paper calls high",
          ("indoor",), judge_indoor_blooming,
          differs="\"drastically\" is read as at least doubling, and \"unable to be determined\" as no fix on most "
                  "frames or a mean above 0.5 m: the paper gives neither number."),
    Claim(14, "paper", "§5.2",
          "the experiment results showed that with proper settings of the camera exposure, the proposed positioning "
          "algorithm could successfully determine the position of the camera with reasonable accuracies. Without the "
          "proposed algorithm, positioning of the camera was not possible in the sense that the errors were "
          "unacceptably high, which were tens of the size of the experimental room.",
          "one camera fails where the two-camera algorithm positions",
          "per blooming level k <= 3 of §5's room with the second camera 0.3 m higher: the single-camera DLT "
          "(Eq. 3-5) and the two-camera solver on the same frames",
          "at every level k <= 3: the single-camera DLT has no fix on most frames or a mean above 5 m (larger than "
          "the room), and the two-camera solver a fix on most frames and a mean below 0.5 m",
          "the sentence is a contrast: one camera fails where two succeed, on the same frames",
          ("indoor",), judge_one_camera,
          differs="judged in §5's room with the second camera 0.3 m higher (0.42 m from the first, not 0.3 m), not "
                  "in the room as the paper gives it (both cameras 2.1 m below the ceiling): there every LED and both cameras make every effective point "
                  "of Eq. 18 coplanar, so the paper's two-camera DLT is as degenerate as one camera's and no contrast "
                  "can show (claim 12). The room's numbers are given beside the verdict. \"Tens of the size of the "
                  "room\" is read as failing to position or an error beyond the room's size (5 m)."),
    Claim(15, "paper", "§5.2, Fig. 22",
          "It can be seen through the figure that the errors in detecting the LED pixel coordinate increases when "
          "the blooming effect increases.",
          "the LED pixel-coordinate error grows with the blooming level",
          "the RMS error of every detected centroid against the lamp's projected centre, per blooming level of §5's "
          "room [px]",
          "the error at the last level with detections at least 20 % and 0.02 px above the first level's",
          "\"increases when the blooming effect increases\": larger at the top of the levels than at the bottom",
          ("indoor",), judge_pixel_error, columns=(DETECTOR,),
          differs="the metric is not the paper's: Fig. 22 is the standard deviation of each LED's pixel coordinates "
                  "over images taken at one exposure, as a percentage of the LED's size in pixels; ours is the RMS "
                  "distance of the centroids from the projected centres, in pixels (it includes any bias, and is not "
                  "divided by a size that grows with the halo). Its floor is 0.02 px, not 1 mm."),
    Claim(16, "project", "(ours) the limit", "",
          "the rig solver's error is within 0.5-3x the CRLB at every speed",
          "RMSE over the CRLB (the rig geometry's bound at the centroid noise measured on the same frames) at each "
          "speed, exact speedometer",
          "every ratio in (0.5, 3)",
          "an efficient estimator's RMSE is its bound: within a few times of it, and not far below (which would "
          "mean a wrong bound or noise measurement)", ("speed",), judge_crlb, columns=(RIG,)),
    Claim(17, "project", "(ours) VLC", "",
          "IDs decoded from the light position as well as known IDs",
          "the default drive (lamps broadcasting their IDs) with decoded IDs and with the truth oracle, one seed per "
          "speed for both: the rig solver's RMSE on the frames both runs fixed, and the decoded run's fix rate over "
          "every frame",
          "at every speed: decoded RMSE at most 1.2x the truth run's on the frames both fixed, and >= 95 % of the "
          "decoded run's frames fixed",
          "\"as well as\" compared on the same frames of the same drive: the frames before the first decode count in "
          "the fix rate, not in the error", ("ids",), judge_ids, columns=(RIG,)),
)

# Sentences of the paper with a checkable claim that no rule here judges, and why.
NOT_JUDGED = (
    ("§4.3.2, Fig. 12", "the sudden changes in the Y error where the nearest LED leaves the view, and the errors' "
     "repetitive pattern with the lamp spacing", "a pattern along the road: see sweeps/distance/distance.png; no rule"),
    ("§6", "\"By using the compensation, these variations of errors are almost eliminated\" (along the road)",
     "needs the spread of the per-frame errors along the road (samples.csv), which is not committed"),
    ("§6", "\"the error without compensation noticeably increases while that with compensation just slightly "
     "increases when the resolution decreases\"", "no rule yet (claim 6 judges §4.3.3's sentences on Fig. 13)"),
    ("§4.3.5, Fig. 17", "the maximum error rising beyond 55 mm, and the compensated mean \"steady\" from 55 to 100 mm",
     "no rule yet (claim 8 judges §6's \"best at 50-55 mm\")"),
)
