"""docs/ cannot go stale: the deterministic rows of docs/comparison.csv (the ideal plant, one run
each) are run again and compared with the committed file, and docs/reproduction.md must be what
benchmarks/reproduction_doc.py renders from the committed data files. Likewise docs/adaptation.md
(benchmarks/adaptation_doc.py): rendered from docs/adaptation.csv and adaptation.json, some of its
runs (the walkon plant, seed 1) and the guards' reach computed again.

The whole report against a fresh run of every row, sweep and figure is
``python benchmarks/reproduction_doc.py --check`` (some minutes; not part of this file).
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
from pathlib import Path

import pytest

from gacpp.study.compare import METRICS, VARIANTS, run_comparison

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _doc_module(name: str = "reproduction_doc"):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _committed_rows(scenario: str) -> dict[str, dict]:
    with open(DOCS / "comparison.csv") as fh:
        return {r["variant"]: r for r in csv.DictReader(fh) if r["scenario"] == scenario}


def test_ideal_rows_of_the_comparison_are_what_a_fresh_run_gives():
    """Every variant on the ideal plant (no randomness: one run each), in-process, against the
    committed rows (written by the FMU engine, which equals it to 1e-12 rad) to 1e-6."""
    duration = json.loads((DOCS / "reproduction.json").read_text())["duration"]
    committed = _committed_rows("ideal")
    assert set(committed) == set(VARIANTS)
    fresh = run_comparison("ideal", seeds=(1,), duration=duration)
    for row in fresh:
        old = committed[row["variant"]]
        for key in METRICS:
            assert float(old[key]) == pytest.approx(row[key], rel=1e-6, abs=1e-9), (row["variant"], key)
        assert old["stable"] == str(row["stable"]), row["variant"]


def test_reproduction_md_is_rendered_from_the_committed_data():
    text = _doc_module().render(DOCS)
    committed = (DOCS / "reproduction.md").read_text()
    assert text == committed, "docs/reproduction.md is stale: run python benchmarks/reproduction_doc.py"


def test_the_csv_comparison_of_the_check_finds_a_changed_number(tmp_path):
    """--check compares numbers to 1e-6: a planted change of 1e-5 is reported, rounding is not."""
    doc = _doc_module()
    rows = list(csv.DictReader(open(DOCS / "comparison.csv")))
    fields = list(rows[0])

    def write(path, change):
        with open(path, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=fields)
            w.writeheader()
            for i, r in enumerate(rows):
                r = dict(r)
                if i == 0:
                    r["rms_error_deg"] = repr(float(r["rms_error_deg"]) * (1 + change))
                w.writerow(r)

    write(tmp_path / "a.csv", 0.0)
    write(tmp_path / "b.csv", 1e-7)
    write(tmp_path / "c.csv", 1e-5)
    assert doc._compare_csv(tmp_path / "a.csv", tmp_path / "b.csv") == []
    found = doc._compare_csv(tmp_path / "a.csv", tmp_path / "c.csv")
    assert len(found) == 1 and "rms_error_deg" in found[0]
    assert math.isnan(doc._num("nan")) and math.isnan(doc._num(""))


# ------------------------------------------------------------------------------------------------
# docs/adaptation.md

#: The runs of docs/adaptation.csv made again: ``(setting, plant, wearer, model, seed, sets)``.
ADAPTATION_RERUN = [
    *(("", "walkon", w, m, 1, []) for w in ("1x", "0.5x")
      for m in ("fixed", "adaptive", "true-mean", "oracle", "oracle-margin")),
    ("", "walkon", "swing-B-down", "adaptive", 1, []),
    ("", "backlash", "2x", "adaptive", 1, []),
    ("adapt_J=false", "walkon", "0.5x", "adaptive", 1, ["controller.adapt_J=false"]),
]


def test_adaptation_md_is_rendered_from_the_committed_data():
    text = _doc_module("adaptation_doc").render(DOCS)
    assert text == (DOCS / "adaptation.md").read_text(), \
        "docs/adaptation.md is stale: run python benchmarks/adaptation_doc.py"


@pytest.mark.integration
def test_runs_of_the_adaptation_study_are_what_a_fresh_run_gives(project_fmus):
    """Some rows of docs/adaptation.csv (every model of the wearers 1x and 0.5x, a drift, the
    backlash plant, a changed parameter; seed 1: C FMUs and in-process) to 1e-9."""
    doc = _doc_module("adaptation_doc")
    committed = {(r["setting"], r["plant"], r["wearer"], r["model"], r["seed"]): r for r in doc.read_rows(DOCS)}
    for case in ADAPTATION_RERUN:
        old = committed[case[:5]]
        fresh = doc.run_case(case, project_fmus["dir"])
        for key in doc.COLUMNS:
            a, b = old[key], fresh[key]
            if isinstance(a, float) and math.isnan(a):
                assert math.isnan(b), (case, key)
            elif isinstance(a, float):
                assert b == pytest.approx(a, rel=1e-9, abs=1e-12), (case, key)
            else:
                assert b == a, (case, key)


def test_the_guards_reach_of_the_adaptation_study_is_the_maps():
    """docs/adaptation.json's verdict on the adaptation's guards is the robustness map's of today's
    controller and parameter table."""
    doc = _doc_module("adaptation_doc")
    committed = json.loads((DOCS / "adaptation.json").read_text())["robustness"]
    fresh = json.loads(json.dumps(doc.guards_reach()))
    _same(fresh, committed, "robustness")


def _same(a, b, where: str) -> None:
    """Equal structures, numbers to 1e-9 relative."""
    if isinstance(b, dict):
        assert isinstance(a, dict) and a.keys() == b.keys(), where
        for k in b:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(b, list):
        assert isinstance(a, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-12), where
    else:
        assert a == b, where
