"""The adaptive controller's study runs on the C FMUs because they give the library's numbers: the
design of models whose squared gain ``(b1 + b0)^2`` libm's pow rounds otherwise than the product
(about 1 in 1000 models; the adaptation meets some in a long run) is the same in both, and a drift
run that meets them gives the same figures on both engines."""

from __future__ import annotations

import importlib.util
import random
import sys
import zipfile
from pathlib import Path

import pytest
from c_controller_support import Slave

from gacpp.core.controller import ControllerConfig, controller_design
from gacpp.core.filters import normalize
from gacpp.core.models import PhaseModel, discretize
from gacpp.fmu import native

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]


def _models_pow_rounds_apart(n: int) -> list[tuple[float, float]]:
    """``n`` stance models (J, B) near Table 2's whose ``(b1 + b0) ** 2`` differs from the product."""
    rng = random.Random(5)
    out = []
    while len(out) < n:
        J, B = 0.036548 * rng.uniform(0.5, 2.0), 76.587 * rng.uniform(0.5, 2.0)
        m = discretize(PhaseModel(J, B), 1e-3)
        x = m.b1 + m.b0
        if x ** 2 != x * x:
            out.append((J, B))
    return out


def test_the_c_design_of_such_models_is_the_librarys(project_fmus, tmp_path):
    unzip = tmp_path / "c"
    zipfile.ZipFile(project_fmus["GacppControllerC"]).extractall(unzip)
    for J, B in _models_pow_rounds_apart(3):
        s = Slave(unzip)
        try:
            assert s.init(J_stance=J, B_stance=B) == [0, 0, 0, 0, 0], s.errors()
            d = controller_design(ControllerConfig(J_stance=J, B_stance=B))
            for which, tfs in ((1, d.ff), (2, d.ff_preview), (3, d.f_theta), (4, d.f_u), (5, d.psi)):
                _, num, den = s.design(which, 0)
                assert (num, den) == normalize(*tfs[0]), (J, B, which)
        finally:
            s.close()


def test_a_drift_run_is_the_same_on_the_c_fmus_and_in_process(project_fmus):
    """Walkon, swing B drifting to 0.5x over 30 s, seed 3, adaptive (40 s): every figure of the
    study's row alike (benchmarks/adaptation.py)."""
    spec = importlib.util.spec_from_file_location("adaptation", ROOT / "benchmarks" / "adaptation.py")
    bench = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("adaptation", bench)
    spec.loader.exec_module(bench)
    c = bench.run_record("adaptive", "swing-B-down", "walkon", 3, engine="c", build=project_fmus["dir"])
    lib = bench.run_record("adaptive", "swing-B-down", "walkon", 3, engine="inprocess")
    assert bench.differences(c, lib) == []
    assert c["updates_swing"] > 50 and c["stable"]
