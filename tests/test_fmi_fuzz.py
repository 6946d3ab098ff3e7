"""Random FMI call sequences per FMU (tests/fmi_fuzz.py), each FMU in a child process.

Asserted per FMU: no fmi2Fatal, no crash of the process, no call that takes more than 5 s, no
non-finite Real answered with fmi2OK, and the sequences reached ordinary work (calls answered
fmi2OK). The values set stay near each variable's start, min and max; the hostile ranges are
tested where their bounds are defined.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

FUZZER = Path(__file__).with_name("fmi_fuzz.py")
MODELS = ("GacppController", "ExoKneePlant", "GaitPattern", "CanopenDrive", "ExoKneeIdealC")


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
