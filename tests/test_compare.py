"""``gacpp compare`` on a wearer unlike Table 2's: the wearer named in the rows, and the adaptive
GACPP (beyond the paper) as a row of the table (gacpp/study/compare.py)."""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest

from gacpp.study.compare import ADAPTIVE, VARIANTS, format_table, run_comparison, wearer_of

HALF_SWING = ["plant.J_swing_factor=0.5", "plant.B_swing_factor=0.5"]


def test_the_wearer_of_a_runs_parameters():
    assert wearer_of([]) == {} and wearer_of(["plant.delay=false", "controller.Kp=500"]) == {}
    assert wearer_of(HALF_SWING) == {"J_swing_factor": 0.5, "B_swing_factor": 0.5}
    assert wearer_of(["plant.B_swing_drift=1", "plant.B_stance_factor=1.0"]) == {"B_swing_drift": 1.0}
    assert wearer_of(["plant.B_swing_factor=0.5", "plant.B_swing_factor=1"]) == {}  # the last one counts
    with pytest.raises(ValueError, match="plant.B_swing_factor"):
        wearer_of(["plant.B_swing_factor=half"])


def test_on_a_lighter_wearer_the_table_has_the_adaptive_row():
    """Half of Table 2's swing J and B (walkon plant, 3 s): the table gains gacpp-dc-adapt, every row
    names the wearer; the fixed GACPP loses the wearer and the adaptive one does not."""
    rows = run_comparison("walkon", seeds=(1,), duration=3.0, extra_sets=HALF_SWING)
    assert [r["variant"] for r in rows] == [*VARIANTS, *ADAPTIVE]
    assert {r["setting"] for r in rows} == {"wearer J_swing_factor=0.5, B_swing_factor=0.5"}
    by = {r["variant"]: r for r in rows}
    assert not by["gacpp-dc"]["stable"] and by["gacpp-dc-adapt"]["stable"]
    assert by["gacpp-dc-adapt"]["rms_error_deg"] < 0.1 * by["gacpp-dc"]["rms_error_deg"]
    assert by["gacpp-dc-adapt"]["paper"].startswith("beyond the paper")
    assert "gacpp-dc-adapt  walkon" in format_table(rows)


def test_on_table_2s_wearer_the_table_is_the_papers():
    rows = run_comparison("ideal", seeds=(1,), duration=0.5, variants=None)
    assert [r["variant"] for r in rows] == list(VARIANTS) and {r["setting"] for r in rows} == {""}
    forced = run_comparison("ideal", seeds=(1,), duration=0.5, variants=["gacpp-dc", "gacpp-dc-adapt"])
    assert [r["variant"] for r in forced] == ["gacpp-dc", "gacpp-dc-adapt"]
    assert [r["variant"] for r in run_comparison("ideal", seeds=(1,), duration=0.5, adaptive=True)][-1] == \
        "gacpp-dc-adapt"
    with pytest.raises(ValueError, match="unknown variant.*gacpp-dc-adapt"):
        run_comparison("ideal", variants=["nope"])


def test_gacpp_compare_on_a_wearer(tmp_path):
    """``gacpp compare --set plant.J_swing_factor=0.5 --set plant.B_swing_factor=0.5``: the printed
    table and comparison.csv have the adaptive row and the wearer."""
    r = subprocess.run([sys.executable, "-m", "gacpp.cli", "compare", "--engine", "inprocess", "--seeds", "1",
                        "--duration", "2", "--out", str(tmp_path), *(a for s in HALF_SWING for a in ("--set", s))],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "gacpp-dc-adapt" in r.stdout and "[wearer J_swing_factor=0.5, B_swing_factor=0.5]" in r.stdout
    with open(tmp_path / "comparison.csv", newline="") as fh:
        rows = {row["variant"]: row for row in csv.DictReader(fh)}
    assert rows["gacpp-dc-adapt"]["setting"] == "wearer J_swing_factor=0.5, B_swing_factor=0.5"
    assert (tmp_path / "comparison.png").stat().st_size > 10_000
