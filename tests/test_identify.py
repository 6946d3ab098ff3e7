"""Tests of gacpp.identify: per-phase RLS / IV identification of J and B.

The data are generated here with scipy's solve_ivp (rtol 1e-10) of the two-phase plant

    stance:  J_st theta'' + B_st theta' = tau + m_st g l_st sin(theta)
    swing:   J_sw theta'' + B_sw theta' = tau - m_sw g l_sw sin(theta)

under a sampled PD loop (Kp = 600, Kd = 0.6, as in the paper) with gravity feed-forward and a
seeded white torque dither, the torque held over each 1 ms sample, phases alternating every 1 s.
Values of J and B differ from the paper's on purpose.
"""

from __future__ import annotations

import json
import logging
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import cont2discrete

from gacpp.core.identify import (
    IdentificationResult,
    PhaseRLS,
    estimate_quantum,
    format_table,
    identify,
    identify_log,
    load_log,
    physical_parameters,
    result_to_dict,
    zoh_coefficients,
)
from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.cosim.results import write_results

TS = 1e-3
G = 9.81
M_ST, L_ST, M_SW, L_SW = 70.5, 0.457, 11.0, 0.237
C_ST = M_ST * G * L_ST  # N m, destabilising in stance
C_SW = M_SW * G * L_SW  # N m, restoring in swing

# (is_stance, J [kg m^2], B [N m s/rad]) per 1 s segment; the third step of each phase changes.
STANCE_A = (0.05, 50.0)
SWING_A = (0.008, 3.0)
STANCE_B = (0.06, 40.0)
SWING_B = (0.010, 4.0)
SEGMENTS = [
    (True, *STANCE_A), (False, *SWING_A),
    (True, *STANCE_A), (False, *SWING_A),
    (True, *STANCE_B), (False, *SWING_B),
]


def _rhs(_t, x, tq, J, B, c):
    return [x[1], (tq + c * math.sin(x[0]) - B * x[1]) / J]


def simulate(segments, *, seg_time=1.0, seed=0, dither=10.0, Kp=600.0, Kd=0.6):
    """Closed-loop two-phase knee with held torque; returns time, theta, tau, stance arrays."""
    rng = np.random.default_rng(seed)
    n_per = int(round(seg_time / TS))
    n = n_per * len(segments)
    t = TS * np.arange(n + 1)
    theta = np.empty(n + 1)
    tau = np.empty(n + 1)
    stance = np.empty(n + 1, dtype=bool)
    x = [0.3, 0.0]
    previous = x[0]
    for k in range(n + 1):
        is_stance, J, B = segments[min(k // n_per, len(segments) - 1)]
        c = C_ST if is_stance else -C_SW
        theta[k] = x[0]
        stance[k] = is_stance
        ref = 0.4 + 0.25 * math.sin(2.0 * math.pi * 0.4 * t[k])
        tq = (Kp * (ref - x[0]) - Kd * (x[0] - previous) / TS - c * math.sin(x[0])
              + dither * rng.uniform(-1.0, 1.0))
        tau[k] = tq
        previous = x[0]
        if k == n:
            break
        sol = solve_ivp(_rhs, (t[k], t[k + 1]), x, args=(tq, J, B, c), method="DOP853",
                        rtol=1e-10, atol=1e-12, first_step=TS / 4)
        x = [float(sol.y[0, -1]), float(sol.y[1, -1])]
    return t, theta, tau, stance


@pytest.fixture(scope="module")
def log():
    return simulate(SEGMENTS)


def _truth(phase, step):
    if phase == "stance":
        return STANCE_A if step < 2 else STANCE_B
    return SWING_A if step < 2 else SWING_B


def _quantise(theta, bits):
    q = 2.0 * math.pi / 2**bits
    return np.round(theta / q) * q


# ---------------------------------------------------------------------------------------------
# discretisation relations


@pytest.mark.parametrize("J, B", [(0.05, 50.0), (0.008, 3.0), (0.036548, 76.587), (1.0, 0.1)])
def test_zoh_coefficients_match_scipy_and_invert(J, B):
    num, den, _ = cont2discrete(([1.0], [J, B, 0.0]), TS, method="zoh")
    num = np.trim_zeros(np.ravel(num), "f")
    p, b1, b0 = zoh_coefficients(J, B, TS)
    np.testing.assert_allclose([b1, b0], num, rtol=1e-7)
    np.testing.assert_allclose(den, [1.0, -(1.0 + p), p], rtol=1e-12)
    J2, B2 = physical_parameters(p, b1, b0, TS)
    assert J2 == pytest.approx(J, rel=1e-9)
    assert B2 == pytest.approx(B, rel=1e-9)


def test_physical_parameters_refuses_non_physical_pole():
    assert all(math.isnan(v) for v in physical_parameters(-0.2, 1e-5, 1e-5, TS))
    assert all(math.isnan(v) for v in physical_parameters(1.0, 1e-5, 1e-5, TS))
    assert all(math.isnan(v) for v in physical_parameters(0.5, -1e-5, 0.0, TS))


# ---------------------------------------------------------------------------------------------
# accuracy


@pytest.mark.parametrize("method", ["iv", "ls"])
def test_noise_free_recovery_within_one_percent(log, method):
    result = identify(*log, method=method)
    assert isinstance(result, IdentificationResult)
    assert result.Ts == pytest.approx(TS, rel=1e-12)
    for phase in ("stance", "swing"):
        pe = result.phase(phase)
        assert pe.identifiable, pe.reason
        assert pe.n_steps == 3 and pe.n_segments == 3
        for i, step in enumerate(pe.steps):
            J, B = _truth(phase, i)
            assert step.valid, step.reason
            assert step.J == pytest.approx(J, rel=1e-2), (phase, i)
            assert step.B == pytest.approx(B, rel=1e-3), (phase, i)
            assert step.se_J < 1e-3 * J and step.se_B < 1e-3 * B


def test_gravity_hold_bias_is_quantified(log):
    """Eq. 3 at the sample instants biases B by a few 0.1 %; the trapezoidal hold removes it."""
    trap = identify(*log, gravity_hold="trapezoid")
    zoh = identify(*log, gravity_hold="zoh")
    for phase in ("stance", "swing"):
        B = _truth(phase, 0)[1]
        err_trap = abs(trap.phase(phase).steps[0].B / B - 1.0)
        err_zoh = abs(zoh.phase(phase).steps[0].B / B - 1.0)
        assert err_trap < 1e-4
        assert 1e-3 < err_zoh < 1e-2


def test_mean_max_min_consistent_with_steps(log):
    result = identify(*log)
    for phase in ("stance", "swing"):
        pe = result.phase(phase)
        J = np.array([s.J for s in pe.steps])
        B = np.array([s.B for s in pe.steps])
        np.testing.assert_array_equal(pe.step_J, J)
        assert pe.J_mean == pytest.approx(J.mean(), rel=1e-15)
        assert (pe.J_max, pe.J_min) == (J.max(), J.min())
        assert pe.B_mean == pytest.approx(B.mean(), rel=1e-15)
        assert (pe.B_max, pe.B_min) == (B.max(), B.min())
        assert pe.J_min <= pe.J_mean <= pe.J_max


def test_parameter_change_between_steps_is_tracked(log):
    result = identify(*log)  # restart=True: each step is identified on its own
    for phase in ("stance", "swing"):
        steps = result.phase(phase).steps
        old, new = _truth(phase, 1), _truth(phase, 2)
        assert steps[1].J == pytest.approx(old[0], rel=1e-2)
        assert steps[2].J == pytest.approx(new[0], rel=1e-2)
        assert steps[2].B == pytest.approx(new[1], rel=1e-3)


def test_continuing_estimator_blends_steps_and_forgetting_follows(log):
    blended = identify(*log, restart=False, lam=1.0)
    forgetting = identify(*log, restart=False, lam=0.99)  # memory ~ 100 rows
    for phase in ("stance", "swing"):
        old, new = _truth(phase, 1), _truth(phase, 2)
        B_blend = blended.phase(phase).steps[2].B
        assert min(old[1], new[1]) + 0.05 * abs(new[1] - old[1]) < B_blend < max(old[1], new[1])
        assert forgetting.phase(phase).steps[2].B == pytest.approx(new[1], rel=1e-3)
        assert forgetting.phase(phase).steps[2].J == pytest.approx(new[0], rel=1e-2)


def test_quantisation_degrades_gracefully_and_iv_removes_ls_bias(log):
    t, theta, tau, stance = log
    noisy = (t, _quantise(theta, 17), tau, stance)  # 17-bit encoder, 4.8e-5 rad
    iv = identify(*noisy, method="iv")
    ls = identify(*noisy, method="ls")
    for phase in ("stance", "swing"):
        for i, step in enumerate(iv.phase(phase).steps):
            J, B = _truth(phase, i)
            assert step.valid, step.reason
            assert step.J == pytest.approx(J, rel=0.06)
            assert step.B == pytest.approx(B, rel=0.01)
    # least squares on the same data: stance J biased low by errors in variables
    J_st = STANCE_A[0]
    iv_err = np.mean([abs(s.J / J_st - 1.0) for s in iv.stance.steps[:2]])
    ls_err = np.mean([abs(s.J / J_st - 1.0) for s in ls.stance.steps[:2]])
    assert ls_err > 0.05 and iv_err < ls_err / 3


def test_white_noise_keeps_damping_and_reports_uncertainty(log):
    t, theta, tau, stance = log
    rng = np.random.default_rng(1)
    result = identify(t, theta + 2e-5 * rng.standard_normal(theta.size), tau, stance)
    for phase in ("stance", "swing"):
        for i, step in enumerate(result.phase(phase).steps):
            J, B = _truth(phase, i)
            assert step.B == pytest.approx(B, rel=0.01)
            assert step.J == pytest.approx(J, rel=0.15)
            assert 0.0 < step.se_J < 0.25 * step.J


# ---------------------------------------------------------------------------------------------
# identifiability


def test_constant_torque_is_not_identifiable():
    n = 3000
    t = TS * np.arange(n)
    theta = np.full(n, 0.3)
    stance = (np.arange(n) // 1000) % 2 == 0
    tau = np.where(stance, -C_ST * math.sin(0.3), C_SW * math.sin(0.3))
    result = identify(t, theta, tau, stance)
    for pe in (result.stance, result.swing):
        assert not pe.identifiable
        assert "excitation" in pe.reason
        assert math.isnan(pe.J_mean) and math.isnan(pe.B_max)
    assert "n/a" in format_table(result)
    with pytest.raises(ValueError, match="stance phase not identifiable.*excitation"):
        identify(t, theta, tau, stance, strict=True)


def test_missing_phase_and_short_segments_are_reported(log):
    t, theta, tau, stance = log
    n = 1500
    result = identify(t[:n], theta[:n], tau[:n], stance[:n], min_rows=600)
    assert result.stance.identifiable and result.stance.n_steps == 1
    assert not result.swing.identifiable
    assert result.swing.n_segments == 1 and not result.swing.steps
    assert "shorter than min_rows" in result.swing.reason
    only = identify(t[:900], theta[:900], tau[:900], stance[:900])
    assert "no swing segment" in only.swing.reason


# ---------------------------------------------------------------------------------------------
# trace and outputs


def test_trace_ends_at_step_estimates(log):
    result = identify(*log)
    pe = result.stance
    rows = sum(s.n_rows for s in pe.steps)
    assert pe.trace_time.shape == pe.trace_J.shape == pe.trace_B.shape == (rows,)
    assert np.all(np.diff(pe.trace_time) > 0)
    ends = np.cumsum([s.n_rows for s in pe.steps]) - 1
    np.testing.assert_array_equal(pe.trace_J[ends], [s.J for s in pe.steps])
    np.testing.assert_array_equal(pe.trace_time[ends], [s.t_end for s in pe.steps])


def test_format_table_and_dict(log):
    result = identify(*log)
    text = format_table(result)
    words = ("Stance", "Swing", "Mean", "Max", "Min", "kg m^2", "N m s/rad", "Load inertia J",
             "Damping B")
    for word in words:
        assert word in text
    assert f"{result.stance.J_mean:.5g}" in text and f"{result.swing.B_min:.5g}" in text
    d = result_to_dict(result, include_trace=True)
    again = json.loads(json.dumps(d, allow_nan=False))
    assert again["stance"]["J"]["mean"] == pytest.approx(result.stance.J_mean, rel=1e-15)
    assert again["swing"]["n_steps"] == 3
    assert len(again["swing"]["steps"]) == 3
    assert len(again["swing"]["trace"]["J"]) == result.swing.trace_J.size


def test_standard_errors_are_printed_beside_each_estimate(log):
    """Text: an SE column beside each phase's mean / max / min; JSON: se_mean / se_max / se_min.
    The mean's SE is the larger of the steps' propagated SEs and their scatter."""
    result = identify(*log)
    lines = format_table(result).splitlines()
    row = next(x for x in lines if x.startswith("Load inertia J"))
    sw = result.swing
    assert f"{sw.J_mean:.5g}  +- {sw.se_J_mean:.2g}" in row
    d = result_to_dict(result)
    for ph in ("stance", "swing"):
        pe = result.phase(ph)
        J = np.array([s.J for s in pe.steps if s.valid])
        se = np.array([s.se_J for s in pe.steps if s.valid])
        propagated = math.sqrt(np.sum(se ** 2)) / J.size
        scatter = np.std(J, ddof=1) / math.sqrt(J.size)
        assert pe.se_J_mean == pytest.approx(max(propagated, scatter), rel=1e-12)
        top = max((s for s in pe.steps if s.valid), key=lambda s: s.J)
        assert d[ph]["J"]["se_max"] == pytest.approx(top.se_J, rel=1e-15)
        assert d[ph]["J"]["se_mean"] == pytest.approx(pe.se_J_mean, rel=1e-15) and d[ph]["B"]["se_min"] > 0
        assert all(s["residual_std"] > 0 for s in d[ph]["steps"])


def test_a_phase_whose_steps_scatter_beyond_their_errors_is_not_reported_as_good():
    """Three noise-free swing steps of J = 0.008, 0.03, 0.008 kg m^2: each step is exact, but the
    mean (0.015) has a relative standard error of 0.48 from the scatter: refused, not averaged."""
    segments = [(True, *STANCE_A), (False, 0.008, 3.0), (True, *STANCE_A), (False, 0.03, 3.0),
                (True, *STANCE_A), (False, 0.008, 3.0)]
    result = identify(*simulate(segments))
    assert result.swing.n_steps == 3 and not result.swing.identifiable
    assert result.swing.reason.startswith("mean too uncertain: relative standard errors of the mean J 0.4")
    assert math.isnan(result.swing.J_mean) and result.stance.identifiable
    relaxed = identify(*simulate(segments), max_rel_se=0.6)
    assert relaxed.swing.identifiable and relaxed.swing.J_mean == pytest.approx((0.008 + 0.03 + 0.008) / 3, rel=1e-3)


def test_a_phase_with_a_minority_of_valid_steps_is_refused(log):
    """The angle held constant in two of the three swing steps (no motion: not identifiable):
    the one valid step is not reported as the phase's value unless min_valid_fraction allows it."""
    t, theta, tau, stance = log
    theta = theta.copy()
    for a in (1000, 3000):                       # the first two swing segments
        theta[a:a + 1000] = theta[a]
    result = identify(t, theta, tau, stance)
    assert result.swing.n_steps == 1 and not result.swing.identifiable
    assert result.swing.reason.startswith("too few valid steps: 1 of 3 swing steps are identifiable")
    assert identify(t, theta, tau, stance, min_valid_fraction=0.3).swing.identifiable
    with pytest.raises(ValueError, match=r"min_valid_fraction must be in \[0, 1\], got 1.5"):
        identify(*log, min_valid_fraction=1.5)


# ---------------------------------------------------------------------------------------------
# logs


def _write_log(path, t, theta, tau, stance, *, extra=True):
    cols = [t, theta, tau, stance.astype(int)]
    header = "time,theta,tau,stance"
    if extra:
        cols.append(np.zeros_like(t))
        header += ",omega"
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=header, comments="", fmt="%.17g")


def test_csv_round_trip(log, tmp_path):
    path = tmp_path / "walk.csv"
    _write_log(path, *log)
    t, theta, tau, stance = load_log(path)
    np.testing.assert_array_equal(t, log[0])
    np.testing.assert_array_equal(theta, log[1])
    np.testing.assert_array_equal(tau, log[2])
    np.testing.assert_array_equal(stance, log[3])
    assert stance.dtype == bool
    from_file = identify_log(path)
    direct = identify(*log)
    assert from_file.source == str(path)
    assert [s.J for s in from_file.swing.steps] == [s.J for s in direct.swing.steps]


def test_csv_accepts_quoted_header_and_boolean_words(tmp_path):
    path = tmp_path / "q.csv"
    rows = ['"time","theta","tau","stance"']
    rows += [f"{k * TS!r},{0.1 * k!r},1.0,{'true' if k < 10 else 'false'}" for k in range(20)]
    path.write_text("\n".join(rows) + "\n")
    t, theta, tau, stance = load_log(path)
    assert t.size == 20 and stance[:10].all() and not stance[10:].any()


def _bad_log(tmp_path, lines):
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def _good_lines(n=20):
    return ["time,theta,tau,stance"] + [f"{k * TS!r},{0.01 * k!r},2.0,1" for k in range(n)]


def test_bad_log_missing_column(tmp_path):
    lines = [",".join(["time", "theta", "stance"])] + [f"{k * TS},0.0,1" for k in range(20)]
    with pytest.raises(ValueError, match=r"bad\.csv: missing column 'tau'"):
        load_log(_bad_log(tmp_path, lines))


def test_bad_log_non_monotonic_time(tmp_path):
    lines = _good_lines()
    lines[6] = f"{3 * TS!r},0.05,2.0,1"  # line 7 goes back in time
    with pytest.raises(ValueError, match=r"time must be strictly increasing.* at line 7"):
        load_log(_bad_log(tmp_path, lines))


def test_bad_log_nan(tmp_path):
    lines = _good_lines()
    lines[4] = f"{3 * TS!r},nan,2.0,1"
    with pytest.raises(ValueError, match=r"column 'theta' is not finite \(nan\) at line 5"):
        load_log(_bad_log(tmp_path, lines))
    lines = _good_lines()
    lines[9] = f"{8 * TS!r},0.08,inf,1"
    with pytest.raises(ValueError, match=r"column 'tau' is not finite \(inf\) at line 10"):
        load_log(_bad_log(tmp_path, lines))


def test_bad_log_empty_short_nonuniform_and_garbage(tmp_path):
    with pytest.raises(ValueError, match="file is empty"):
        load_log(_bad_log(tmp_path, [""]))
    with pytest.raises(ValueError, match="file is empty.*no data rows"):
        load_log(_bad_log(tmp_path, ["time,theta,tau,stance"]))
    with pytest.raises(ValueError, match="too few samples: got 5"):
        load_log(_bad_log(tmp_path, _good_lines(5)))
    lines = _good_lines()
    lines[12] = f"{11.5 * TS!r},0.11,2.0,1"
    with pytest.raises(ValueError, match="non-uniform sampling"):
        load_log(_bad_log(tmp_path, lines))
    lines = _good_lines()
    lines[3] = f"{2 * TS!r},abc,2.0,1"
    with pytest.raises(ValueError, match="column 'theta' has non-numeric value 'abc' at line 4"):
        load_log(_bad_log(tmp_path, lines))
    lines = _good_lines()
    lines[3] = f"{2 * TS!r},0.02,2.0,2"
    with pytest.raises(ValueError, match="column 'stance' must be 0 or 1, got 2.0 at line 4"):
        load_log(_bad_log(tmp_path, lines))
    with pytest.raises(ValueError, match="cannot open log"):
        load_log(tmp_path / "absent.csv")


def test_identify_validates_arrays_and_options(log):
    t, theta, tau, stance = log
    bad = theta.copy()
    bad[7] = np.nan
    with pytest.raises(ValueError, match=r"column 'theta' is not finite \(nan\) at index 7"):
        identify(t, bad, tau, stance)
    with pytest.raises(ValueError, match="tau has 10 samples, time has"):
        identify(t, theta, tau[:10], stance)
    with pytest.raises(ValueError, match="m_stance must be >= 0, got -1"):
        identify(t, theta, tau, stance, m_stance=-1.0)
    with pytest.raises(ValueError, match=r"lam \(forgetting factor\) must be in \(0, 1\], got 1.5"):
        identify(t, theta, tau, stance, lam=1.5)
    with pytest.raises(ValueError, match="method must be one of"):
        identify(t, theta, tau, stance, method="tls")
    with pytest.raises(ValueError, match="does not match Ts=0.002"):
        identify(t, theta, tau, stance, Ts=2e-3)


# ---------------------------------------------------------------------------------------------
# online estimator


def _feed(rls, theta, tau, start, stop):
    for i in range(start, stop):
        rls.update(theta[i], tau[i])


@pytest.mark.parametrize("method", ["iv", "ls"])
def test_state_get_set_gives_identical_continuation(log, method):
    _t, theta, tau, _stance = log
    a = PhaseRLS(TS, gravity_gain=C_ST, lam=0.999, method=method)
    _feed(a, theta, tau, 0, 400)
    state = json.loads(json.dumps(a.get_state()))  # plain data, survives JSON
    b = PhaseRLS(TS, gravity_gain=C_ST, lam=0.999, method=method)
    b.set_state(state)
    _feed(a, theta, tau, 400, 990)
    _feed(b, theta, tau, 400, 990)
    a.update(theta[990])
    b.update(theta[990])
    assert a.estimate == b.estimate
    assert a.parameters == b.parameters
    assert a.get_state() == b.get_state()
    J, B = a.estimate
    assert J == pytest.approx(STANCE_A[0], rel=1e-2)
    assert B == pytest.approx(STANCE_A[1], rel=1e-3)


def test_set_state_refuses_other_configuration():
    a = PhaseRLS(TS, gravity_gain=C_ST)
    b = PhaseRLS(2 * TS, gravity_gain=C_ST)
    msg = r"state Ts=0.001 is incompatible with this estimator's Ts=0.002"
    with pytest.raises(ValueError, match=msg):
        b.set_state(a.get_state())
    with pytest.raises(ValueError, match="state version must be 1"):
        a.set_state({"version": 0})


def test_online_segment_protocol():
    rls = PhaseRLS(TS)
    assert not rls.update(0.0, 1.0)
    assert not rls.update(0.001, 1.0)
    assert rls.update(0.003, 1.0)
    assert rls.update(0.006)  # closes the segment
    with pytest.raises(RuntimeError, match="segment is closed"):
        rls.update(0.01, 1.0)
    rls.start_segment()
    assert not rls.update(0.0, 1.0)
    with pytest.raises(ValueError, match="theta must be finite, got nan"):
        rls.update(float("nan"), 1.0)


def test_online_estimator_matches_batch_least_squares(log):
    """RLS with a negligible prior equals the batch least-squares solution of the ARX rows."""
    _t, theta, tau, _stance = log
    rls = PhaseRLS(TS, gravity_gain=C_ST, method="ls")
    _feed(rls, theta, tau, 0, 1000)
    rls.update(theta[1000])
    g = C_ST * np.sin(theta[:1001])
    T = tau[:1000] + 0.5 * (g[:-1] + g[1:])
    k = np.arange(1, 1000)
    X = np.column_stack([(theta[k] - theta[k - 1]) / TS, T[k], T[k - 1]])
    y = (theta[k + 1] - theta[k]) / TS
    p, c1, c0 = np.linalg.lstsq(X, y, rcond=None)[0]
    np.testing.assert_allclose(rls.parameters, (p, c1 * TS, c0 * TS), rtol=1e-6)


def test_forgetting_does_not_wind_up_without_excitation():
    rls = PhaseRLS(TS, lam=0.9, p0=1e6)
    for k in range(3000):
        rls.update(0.3, 5.0)  # knee at rest, constant torque: no information
    state = rls.get_state()
    assert max(abs(v) for v in state["P_ls"] + state["P_iv"]) <= 3e6
    assert rls.excitation() == pytest.approx(0.0, abs=1e-12)


def test_load_log_reads_another_torque_column(tmp_path):
    lines = ["time,theta,tau,tau_applied,stance"]
    lines += [f"{k * TS!r},{0.01 * k!r},2.0,{0.5 * k!r},1" for k in range(20)]
    path = _bad_log(tmp_path, lines)
    _t, _theta, tau, _stance = load_log(path, tau_column="tau_applied")
    np.testing.assert_array_equal(tau, 0.5 * np.arange(20))
    lines[5] = f"{4 * TS!r},0.04,2.0,nan,1"
    with pytest.raises(ValueError, match=r"column 'tau_applied' is not finite \(nan\) at line 6"):
        load_log(_bad_log(tmp_path, lines), tau_column="tau_applied")
    with pytest.raises(ValueError, match="missing column 'tau_meas'"):
        identify_log(path, tau_column="tau_meas")


# ---------------------------------------------------------------------------------------------
# held-out: logs of the project's own closed loop (in-process engine), and why a phase is refused

FINE = "plant.encoder_counts=4194304"   # 22 bits: a quantum of 1.5e-6 rad
RIGID = ["plant.actuator=false", "plant.compliance=false", "plant.disturbance=false"]


def _walk(sets, duration=12.0, dither=10.0):
    """PD walking on the walkon plant with the controller's PRBS dither (seed 1 of the plant)."""
    return simulate_inprocess(make_setup("pd", "walkon", duration, [
        *sets, f"controller.dither_amplitude={dither}", "plant.seed=1"])).data


@pytest.fixture(scope="module")
def rigid_log():
    """Rigid transmission without torque lag, 1-ms delay, Table 2 variation per step, fine
    encoder, 10 N m dither: what the ZOH model describes, apart from the delay."""
    return _walk([*RIGID, FINE])


def _per_step_errors(result, data, phase):
    """Relative error of each valid step's J and B against the plant's J and B of that step."""
    errors = []
    for s in result.phase(phase).steps:
        assert s.valid, s.reason
        inside = (data["time"] >= s.t_start) & (data["time"] <= s.t_end)
        errors.append((s.J / data["J"][inside].mean() - 1.0, s.B / data["B"][inside].mean() - 1.0))
    return np.array(errors)


def test_command_torque_with_known_delay_identifies_both_phases_within_5_percent(rigid_log):
    """A drive logs the command torque, which acts one bus cycle later: aligned by tau_delay=1,
    every step of both phases gives J and B within 5 % of the plant's (measured: 0.2 %)."""
    d = rigid_log
    result = identify(d["time"], d["theta"], d["tau"], d["stance"] > 0.5, tau_delay=1)
    for phase in ("stance", "swing"):
        errors = _per_step_errors(result, d, phase)
        assert len(errors) == 6
        assert np.max(np.abs(errors)) < 0.05, (phase, errors)
    assert result.options["tau_delay"] == 1


def test_the_unaligned_command_torque_is_biased(rigid_log):
    """The same log with the delay ignored: the fit is off by far more than 5 % in stance."""
    d = rigid_log
    result = identify(d["time"], d["theta"], d["tau"], d["stance"] > 0.5)
    J = result.stance.J_mean
    assert not math.isfinite(J) or abs(J / d["J"][d["stance"] > 0.5].mean() - 1.0) > 0.5


def test_tau_applied_is_the_torque_at_the_end_of_the_previous_interval(rigid_log):
    d = rigid_log
    result = identify(d["time"], d["theta"], d["tau_applied"], d["stance"] > 0.5, tau_delay=-1)
    for phase in ("stance", "swing"):
        assert np.max(np.abs(_per_step_errors(result, d, phase))) < 0.05


def test_a_14_bit_encoder_refuses_stance_for_the_quantum_against_the_motion():
    """The 14-bit quantum (3.8e-4 rad) is larger than the per-sample motion the dither's torque
    changes cause in stance (Ts / B_st x 20 N m ~ 2.6e-4 rad): stance is refused and says so;
    swing, with ten times less damping, is identified."""
    d = _walk(RIGID)
    assert estimate_quantum(d["theta"]) == pytest.approx(2 * math.pi / 16384, rel=1e-9)
    result = identify(d["time"], d["theta"], d["tau"], d["stance"] > 0.5, tau_delay=1)
    assert not result.stance.identifiable
    assert "quantum against motion" in result.stance.reason and "0.00038 rad" in result.stance.reason
    assert result.swing.identifiable
    assert np.max(np.abs(_per_step_errors(result, d, "swing"))) < 0.05


def test_compliance_refuses_stance_as_a_model_mismatch():
    """With the two-mass transmission (and torque lag) the fine encoder resolves the motion, but
    the rigid ZOH model does not describe the stance data: refused as a model mismatch."""
    d = _walk([FINE, "plant.disturbance=false"])
    result = identify(d["time"], d["theta"], d["tau"], d["stance"] > 0.5, tau_delay=1)
    assert not result.stance.identifiable
    assert "model mismatch" in result.stance.reason


def test_project_result_csv_and_fmpy_csv_are_read(rigid_log, tmp_path):
    """result.csv (header 'time [s]', 'theta [rad]', ...) and the CSV of fmpy simulate (quoted
    names, True/False) give the same identification as the arrays."""
    d = rigid_log
    res = simulate_inprocess(make_setup("pd", "walkon", 12.0, [
        *RIGID, FINE, "controller.dither_amplitude=10.0", "plant.seed=1"]))
    write_results(res, tmp_path)
    assert open(tmp_path / "result.csv").readline().startswith("time [s],")
    direct = identify(d["time"], d["theta"], d["tau"], d["stance"] > 0.5, tau_delay=1)
    from_csv = identify_log(tmp_path / "result.csv", tau_column="tau", tau_delay=1)
    assert from_csv.stance.J_mean == pytest.approx(direct.stance.J_mean, rel=1e-9)
    fmpy_csv = tmp_path / "fmpy.csv"
    with open(fmpy_csv, "w") as fh:
        fh.write('"time","theta","stance","tau"\n')
        for k in range(len(d["time"])):
            fh.write(f"{float(d['time'][k])!r},{float(d['theta'][k])!r},{bool(d['stance'][k] > 0.5)},"
                     f"{float(d['tau'][k])!r}\n")
    from_fmpy = identify_log(fmpy_csv, tau_delay=1)
    assert from_fmpy.swing.B_mean == pytest.approx(direct.swing.B_mean, rel=1e-9)


def test_not_identifiable_is_logged_once_at_info_level(caplog):
    """The reason is in the result (and in format_table's note), so it is not also a warning."""
    n = 3000
    t = TS * np.arange(n)
    stance = (np.arange(n) // 1000) % 2 == 0
    with caplog.at_level("INFO", logger="gacpp.core.identify"):
        result = identify(t, np.full(n, 0.3), np.full(n, 1.0), stance)
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert format_table(result).count("stance not identifiable") == 1


def test_tau_delay_is_validated(log):
    with pytest.raises(ValueError, match="tau_delay must be an integer"):
        identify(*log, tau_delay=1.5)
    with pytest.raises(ValueError, match="tau_delay must be an integer"):
        identify(*log, tau_delay=5000)
