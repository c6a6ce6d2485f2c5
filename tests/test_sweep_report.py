"""docs/REPORT.md is what the data committed in docs/sweeps/ gives, byte for byte; a
sweep publishes the summary the report reads; `drive-sim sweep report`'s options."""

from __future__ import annotations

import json
from pathlib import Path

from drive_sim.studies import sweep, sweep_report
from drive_sim.cli import main

DOCS = Path(__file__).resolve().parent.parent / "docs"


def test_committed_report_is_what_the_committed_data_gives(tmp_path, capsys):
    out = tmp_path / "T.md"
    assert main(["sweep", "report", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"report: {out}"
    assert out.read_bytes() == (DOCS / "REPORT.md").read_bytes(), "docs/REPORT.md is stale: run `drive-sim sweep report`"


def test_readme_figures_are_what_the_committed_data_gives():
    import importlib.util

    spec = importlib.util.spec_from_file_location("readme_figures", DOCS / "readme_figures.py")
    figures = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(figures)
    names = []
    for page in figures.PAGES:  # README.md and the docs pages the figures live on
        text = page.read_text(encoding="utf-8")
        names += [m.group("name") for m in figures.BLOCK.finditer(text)]
        assert figures.render(text) == text, f"{page.name}'s generated figures are stale: run docs/readme_figures.py"
    assert sorted(names) == sorted(figures.MAKERS)  # every block on exactly one page


def test_every_sweep_has_its_data_committed():
    for name in sweep.SWEEPS:
        folder = DOCS / "sweeps" / name
        assert (folder / "summary.csv").exists() and (folder / "meta.json").exists(), name
        assert (folder / f"{name}.png").exists(), name
        meta = json.loads((folder / "meta.json").read_text())
        assert meta["sweep"] == name and "samples" not in meta  # no paths of the machine that ran it
        assert {"code", "date_utc", "frames", "quick"} <= set(meta), name
        # a few kB each
        assert (folder / "summary.csv").stat().st_size < 100_000
    assert (DOCS / "sweeps" / "ids" / "paired.csv").exists()


def test_a_sweep_publishes_what_the_report_reads(tmp_path):
    out, data = tmp_path / "out", tmp_path / "docs" / "sweeps"
    (data / "resolution").mkdir(parents=True)
    (data / "resolution" / "paired.csv").write_text("stale\n")  # an older run's file
    meta = sweep.run_sweep("resolution", quick=True, workers=1, out_dir=out, progress=False, publish_dir=data)
    dest = data / "resolution"
    assert meta["published"] == str(dest)
    assert sorted(p.name for p in dest.iterdir()) == ["meta.json", "resolution.png", "summary.csv"]
    assert (dest / "summary.csv").read_bytes() == (out / "summary.csv").read_bytes()
    published = json.loads((dest / "meta.json").read_text())
    assert published["quick"] and not {"samples", "summary", "plot", "report"} & set(published)
    assert published["code"] is None or len(published["code"]["commit"]) == 12
    report = sweep_report.build_report(sweep.SWEEPS, data)
    row = next(line for line in report.splitlines() if line.startswith("| 6 |"))
    assert row.count("(quick)") == 2  # both solvers judged on the quick data
    assert "`drive-sim sweep resolution --quick`: 3 tasks" in report


def test_a_quick_sweep_publishes_nothing_unless_asked(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep, "DOCS_SWEEPS", tmp_path / "docs_sweeps")
    meta = sweep.run_sweep("resolution", quick=True, workers=1, out_dir=tmp_path / "out", progress=False)
    assert "published" not in meta and not (tmp_path / "docs_sweeps").exists()


def test_report_with_no_data_says_not_run_yet(tmp_path):
    report = sweep_report.build_report(sweep.SWEEPS, tmp_path / "empty")
    assert "Paper DLT: 15 not run yet. Rig solver: 15 not run yet." in report
    assert "**The project's claims: 2** (rig solver): 2 not run yet." in report
    assert f"Not run yet: {', '.join(sweep.SWEEPS)}." in report


def test_report_refuses_an_unwritable_out_in_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["sweep", "report", "--out", str(blocker / "T.md")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--out" in err and len(err.splitlines()) == 1, err
