"""examples/sweep_wearer.toml: wearers at factors of Table 2, GACPP with fixed and adaptive nominal
models, on the native FMU set. A few of its runs, against the in-process engine."""

from __future__ import annotations

from pathlib import Path

import pytest

from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.cosim.master import CoSimulation
from gacpp.study.sweep import FMU_SETS, load_spec
from gacpp.study.sweep.worker import classify, run_metrics

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "sweep_wearer.toml"
FACTORS = ("B_swing_factor", "B_stance_factor", "J_swing_factor", "J_stance_factor")


def _inprocess_sets(run) -> list[str]:
    """The run's inputs as the in-process engine's ``--set`` strings."""
    out = []
    for key, value in run.inputs.items():
        if key in ("plant.scenario", "controller.mode"):
            continue
        text = str(value).lower() if isinstance(value, (bool, str)) else repr(value)
        out.append(f"{key}={text}")
    return out


@pytest.mark.integration
def test_the_wearer_sweep_runs_knees_with_both_controllers(project_fmus):
    """200 runs, 100 knees each with adapt off and on (paired: the same factors and seed), factors
    within the spec's ranges; the first knee and the first one whose swing B is below 0.6x Table 2
    run on the native set as the sweep runs them, each equal to the in-process run of the same
    parameters, and on the light one the fixed models fail (saturated) where the adaptive ones
    hold."""
    spec = load_spec(SPEC, build_dir=project_fmus["dir"])
    assert spec.fmu_set == "native" and {p.name for p in spec.fmus.values()} == {
        f"{m}.fmu" for m in FMU_SETS["native"].values()}
    plan = spec.plan()
    assert len(plan) == 200 and [bool(r.params["controller"]["adapt"]) for r in plan[:2]] == [False, True]
    for a, b in zip(plan[::2], plan[1::2]):
        assert {k: a.inputs[f"plant.{k}"] for k in (*FACTORS, "seed")} == {
            k: b.inputs[f"plant.{k}"] for k in (*FACTORS, "seed")}
    for r in plan:
        assert 0.4 <= r.inputs["plant.B_swing_factor"] <= 2.5 and 0.5 <= r.inputs["plant.J_stance_factor"] <= 2.0
    light = next(i for i in range(0, len(plan), 2) if plan[i].inputs["plant.B_swing_factor"] < 0.6)
    chosen = [plan[0], plan[1], plan[light], plan[light + 1]]
    reasons = []
    with CoSimulation(spec.fmus, None, master=spec.master) as cs:
        for run in chosen:
            data, _u, info = cs.run(spec.duration, parameters=run.params)
            assert not info["error"], info["error"]
            m = run_metrics(data, cs.h, run.tau_max)
            reasons.append(classify(m, run.tau_max, spec.failure))
            ref = simulate_inprocess(make_setup("gacpp", "walkon", spec.duration, _inprocess_sets(run))).summary
            assert m["rms_error_deg"] == pytest.approx(ref["rms_error_deg"], rel=1e-9), run.inputs
            assert m["stable"] == ref["stable"]
    assert reasons[2].startswith("saturated") and reasons[3] == ""
