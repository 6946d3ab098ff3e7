"""Tests of the hybrid knee plant's random effects (variation, disturbance), reset and state
restore, time and step sizes (plants.knee, plants.disturbance)."""

from __future__ import annotations

import copy
import json
import pickle

import numpy as np
import pytest
from plant_support import PAT, TS, pd_torque, run

from gacpp.plants import TABLE2, KneePlant, KneePlantConfig, scenario


# ---------------------------------------------------------------------------- variation
def test_variation_within_table_and_only_at_segment_starts():
    p = KneePlant(KneePlantConfig(variation=True, seed=11))
    seen = {True: [], False: []}
    prev = None
    for k in range(9000):                   # 4.5 gait cycles, with 0.5-s segments below
        st = (k // 500) % 2 == 0
        p.step(0.0, st, TS)
        if k % 500 == 0:
            seen[st].append((p.J, p.B))
            assert p.segment == k // 500 + 1
        else:
            assert (p.J, p.B) == prev       # constant inside a segment
        prev = (p.J, p.B)
    for st, name in ((True, "stance"), (False, "swing")):
        J = np.array([v[0] for v in seen[st]])
        B = np.array([v[1] for v in seen[st]])
        _, jmax, jmin = TABLE2[name]["J"]           # (mean, max, min), the paper's order
        _, bmax, bmin = TABLE2[name]["B"]
        assert np.all((J >= jmin) & (J <= jmax)) and np.all((B >= bmin) & (B <= bmax))
        assert len(set(J)) == len(J)         # a new draw at every segment
    off = KneePlant(KneePlantConfig())
    off.step(0.0, False, TS)
    assert (off.J, off.B) == (TABLE2["swing"]["J"][0], TABLE2["swing"]["B"][0])


# ---------------------------------------------------------------------------- disturbance
def _disturbance_trace(seed: int, n: int = 4000) -> np.ndarray:
    p = KneePlant(KneePlantConfig(disturbance=True, seed=seed))
    d = []
    for k in range(n):
        p.step(0.0, PAT.reference(k * TS)[1], TS)
        d.append(p.d_human)
    return np.array(d)


def test_disturbance_deterministic_and_seeded():
    a, b, c = _disturbance_trace(5), _disturbance_trace(5), _disturbance_trace(6)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    cfg = KneePlantConfig()
    bound = cfg.slant_torque_max + cfg.crutch_count_max * cfg.crutch_torque_max
    assert np.max(np.abs(a)) <= bound
    assert np.max(np.abs(a)) > 3.0           # something happens
    # zero in swing (samples 1000..1999 and 3000..3999 step in swing)
    assert np.all(a[1000:1999] == 0.0) and np.all(a[3000:3999] == 0.0)
    # smooth inside a stance: 1-ms increments far below the pulse amplitudes
    assert np.max(np.abs(np.diff(a[:999]))) < 3.0


def test_disturbance_events_within_configured_ranges():
    cfg = KneePlantConfig(disturbance=True, seed=2)
    p = KneePlant(cfg)
    for seg in range(20):
        p.step(0.0, seg % 2 == 0, TS)
        ev = p.disturbance_events
        if seg % 2:
            assert ev["slant"] is None and ev["impacts"] == []
            continue
        t_start, ramp, level = ev["slant"]
        assert t_start == p.segment_start
        assert cfg.slant_ramp_min <= ramp <= cfg.slant_ramp_max
        assert abs(level) <= cfg.slant_torque_max
        assert cfg.crutch_count_min <= len(ev["impacts"]) <= cfg.crutch_count_max
        for onset, dur, peak in ev["impacts"]:
            assert cfg.crutch_onset_min <= onset - t_start <= cfg.crutch_onset_max
            assert cfg.crutch_duration_min <= dur <= cfg.crutch_duration_max
            assert cfg.crutch_torque_min <= abs(peak) <= cfg.crutch_torque_max


def test_disturbance_stream_independent_of_variation():
    a = _disturbance_trace(9)
    p = KneePlant(KneePlantConfig(disturbance=True, variation=True, seed=9))
    d = []
    for k in range(4000):
        p.step(0.0, PAT.reference(k * TS)[1], TS)
        d.append(p.d_human)
    assert np.array_equal(a, np.array(d))


# ---------------------------------------------------------------------------- reset, state
def test_reset_equals_fresh_instance():
    cfg = scenario("walkon", seed=3, delay_s=1.4e-3)
    p = KneePlant(cfg)
    first = run(p, 2300)
    p.reset()
    assert run(p, 2300) == first
    assert run(KneePlant(cfg), 2300) == first


@pytest.mark.parametrize("transport", ["direct", "json", "pickle"])
def test_state_restore_continues_bit_for_bit(transport):
    cfg = scenario("walkon", seed=8, delay_s=1.4e-3)     # fractional delay: queue not empty
    p = KneePlant(cfg)
    run(p, 1234)                            # through the first stance into the swing
    run(p, 1000, t0=1.234)                  # 2nd stance: t = 2.234 s, inside a crutch impact
    assert any(on < p.t < on + dur for on, dur, _ in p.disturbance_events["impacts"])
    state = p.get_state()
    if transport == "json":
        state = json.loads(json.dumps(state))
    elif transport == "pickle":
        state = pickle.loads(pickle.dumps(state))
    else:
        state = copy.deepcopy(state)
    expected = run(p, 2000, t0=2.234)            # to 4.234 s: new draws at 3 s and 4 s
    other = KneePlant()                      # another configuration: restored from the state
    other.set_state(state)
    assert other.config == cfg
    assert run(other, 2000, t0=2.234) == expected
    p.set_state(state)
    assert run(p, 2000, t0=2.234) == expected


def test_state_is_plain_data():
    p = KneePlant(scenario("walkon"))
    run(p, 10)
    s = p.get_state()
    assert json.loads(json.dumps(s)) == s


def test_set_state_rejects_garbage():
    p = KneePlant()
    with pytest.raises(ValueError, match="version"):
        p.set_state({"x": [0.0, 0.0]})
    s = p.get_state()
    del s["pending"]
    with pytest.raises(ValueError, match="pending"):
        p.set_state(s)


def test_instances_do_not_share_state():
    a, b = KneePlant(scenario("walkon")), KneePlant(scenario("walkon"))
    run(a, 50)
    assert b.t == 0.0 and b.theta_true == KneePlantConfig().theta0


# ---------------------------------------------------------------------------- step sizes, time
def test_time_is_exact_and_varying_steps_work():
    p = KneePlant()
    for _ in range(1000):
        p.step(0.0, True, TS)
    assert p.t == 1.0
    for _ in range(3):
        p.step(0.0, True, 0.25e-3)
    assert p.t == pytest.approx(1.00075, abs=1e-15)
    for _ in range(4000):
        p.step(0.0, True, 0.25e-3)
    assert p.t == pytest.approx(2.00075, abs=1e-14)


def test_varying_steps_agree_with_fixed_steps():
    # Holding the same command over a 0.3-ms and a 0.7-ms step is the same held input as one
    # 1-ms step: both runs must agree to the integration accuracy.
    a, b = KneePlant(KneePlantConfig(actuator=True)), KneePlant(KneePlantConfig(actuator=True))
    for k in range(2500):
        tau, st = pd_torque(a.theta, a.omega, k * TS)
        a.step(tau, st, TS)
        b.step(tau, st, 0.3e-3)
        b.step(tau, st, 0.7e-3)
        assert a.t == pytest.approx(b.t, abs=1e-13)
        assert a.theta_true == pytest.approx(b.theta_true, abs=1e-9)
        assert a.omega == pytest.approx(b.omega, abs=1e-7)
