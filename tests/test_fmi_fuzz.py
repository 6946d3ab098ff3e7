"""Random FMI call sequences per FMU (tests/fmi_fuzz.py), each FMU in a child process.

Asserted per FMU: no fmi2Fatal, no crash of the process, no call that takes more than 5 s, no
non-finite Real answered with fmi2OK, and the sequences reached ordinary work (calls answered
fmi2OK). The values set stay near each variable's start, min and max, and, in a second pass
(``--wide``), are any finite numbers: bounded doSteps whatever they are given.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

FUZZER = Path(__file__).with_name("fmi_fuzz.py")
MODELS = ("GacppController", "ExoKneePlant", "GaitPattern", "CanopenDrive", "ExoKneeIdealC", "GacppControllerC",
          "GaitPatternC", "ExoKneePlantC")


@pytest.mark.parametrize("model", MODELS)
def test_random_call_sequences(model, project_fmus):
    if model not in project_fmus:
        pytest.skip(f"{model} was not built (no C compiler)")
    proc = subprocess.run([sys.executable, str(FUZZER), str(project_fmus[model]), "20261218", "40", "60"],
                          capture_output=True, text=True, timeout=600)
    last = (proc.stdout.strip().splitlines() or [""])[-1]
    assert proc.returncode == 0, f"exit {proc.returncode}: {last}\n{proc.stderr[-3000:]}"
    assert last.startswith("FUZZ OK"), last
    counts = dict(item.split(":") for item in last.split()[2:])
    assert int(counts.get("0", 0)) > 300 and int(counts.get("3", 0)) > 300, counts  # work done, errors refused
    assert "4" not in counts


@pytest.mark.parametrize("model", MODELS)
def test_random_call_sequences_with_any_finite_value(model, project_fmus):
    """``--wide``: the values set are any finite numbers (1e308, 5e-324, 2^31 - 1, ...): each is
    refused by a bound or gives a doStep that returns within the fuzzer's 5 s."""
    if model not in project_fmus:
        pytest.skip(f"{model} was not built (no C compiler)")
    proc = subprocess.run([sys.executable, str(FUZZER), str(project_fmus[model]), "14", "30", "60", "--wide"],
                          capture_output=True, text=True, timeout=600)
    last = (proc.stdout.strip().splitlines() or [""])[-1]
    assert proc.returncode == 0, f"exit {proc.returncode}: {last}\n{proc.stderr[-3000:]}"
    assert last.startswith("FUZZ OK"), last
    counts = dict(item.split(":") for item in last.split()[2:])
    assert int(counts.get("0", 0)) > 200 and "4" not in counts, counts
