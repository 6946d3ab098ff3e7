"""Tests of the gait pattern (plants.gait) and of its feasibility on the nominal plant."""

from __future__ import annotations

import logging
import math
import os

import numpy as np
import pytest
from support import within

from gacpp.fmu_src.gacpp_pattern_fmu import GaitPatternSlave
from gacpp.plants import (
    DEFAULT_INITIAL_ANGLE,
    GAIT_BOUNDS,
    MAX_CSV_BYTES,
    GaitConfig,
    GaitPattern,
    KneePlantConfig,
    required_torque,
)

logger = logging.getLogger(__name__)


def test_defaults():
    pat = GaitPattern()
    assert pat.initial_angle == pytest.approx(math.radians(5.0), rel=1e-15)
    assert pat.initial_angle == DEFAULT_INITIAL_ANGLE
    assert pat.initial_stance is True
    assert pat.reference(0.0) == (pat.initial_angle, True)
    assert pat.reference(0.5)[0] == pytest.approx(math.radians(12.0), rel=1e-12)
    assert pat.reference(1.5)[0] == pytest.approx(math.radians(60.0), rel=1e-12)


@pytest.mark.parametrize("cfg", [GaitConfig(), GaitConfig(stance_duration=0.6, swing_duration=0.8,
                                                          start_in_stance=False)])
def test_phases_alternate_with_configured_durations(cfg):
    pat = GaitPattern(cfg)
    ts = 1e-3
    k = np.arange(int(6.0 / ts))
    _, stance = pat.sample(k * ts)
    changes = np.flatnonzero(np.diff(stance.astype(int))) + 1
    first, second = ((cfg.stance_duration, cfg.swing_duration) if cfg.start_in_stance
                     else (cfg.swing_duration, cfg.stance_duration))
    expected, t = [], 0.0
    while True:
        for d in (first, second):
            t += d
            if t >= 6.0 - 1e-9:
                break
            expected.append(int(round(t / ts)))
        else:
            continue
        break
    assert list(changes) == expected
    assert bool(stance[0]) is cfg.start_in_stance
    # a switching instant belongs to the phase that starts there
    assert pat.reference(first)[1] is not cfg.start_in_stance
    assert pat.reference(first * (1 + 1e-14))[1] is not cfg.start_in_stance
    assert pat.reference(first - 1e-6)[1] is cfg.start_in_stance


def test_switching_instant_on_rounded_grid():
    pat = GaitPattern(GaitConfig(stance_duration=0.1, swing_duration=0.2))
    # 3 * 0.1 = 0.30000000000000004 and 0.7 - 0.4 = 0.29999999999999993: both are the instant
    # 0.3 s, where the second stance starts.
    assert pat.reference(3 * 0.1)[1] is True
    assert pat.reference(0.7 - 0.4)[1] is True
    assert pat.reference(0.1)[1] is False
    assert pat.reference(0.3 - 1e-6)[1] is False


def test_value_and_velocity_continuous_at_switches():
    pat = GaitPattern()
    eps = 1e-7
    for t in pat.switching_times(6.0):
        left, right = pat.derivatives(t - eps), pat.derivatives(t + eps)
        assert left[0] == pytest.approx(right[0], abs=1e-12)       # value
        assert abs(left[1]) < 1e-5 and abs(right[1]) < 1e-5          # zero velocity
        assert pat.reference(t)[0] == pytest.approx(pat.config.base_angle,
                                                    abs=1e-15)
    # acceleration stays bounded everywhere (no impulse)
    ts = np.linspace(0.0, 4.0, 4001)
    acc = np.array([pat.derivatives(t)[2] for t in ts])
    assert np.max(np.abs(acc)) < 20.0


def test_derivatives_match_finite_differences():
    pat = GaitPattern()
    for t in np.random.default_rng(0).uniform(0.01, 3.99, 50):
        if min(abs(t - s) for s in pat.switching_times(4.0)) < 1e-3:
            continue
        th, om, al = pat.derivatives(float(t))
        d = 1e-5
        fp, fm = pat.reference(t + d)[0], pat.reference(t - d)[0]
        assert om == pytest.approx((fp - fm) / (2 * d), rel=1e-6, abs=1e-8)
        assert al == pytest.approx((fp - 2 * th + fm) / d ** 2, rel=1e-4, abs=1e-3)


def test_reference_is_a_pure_function_of_time():
    pat = GaitPattern()
    ts = np.random.default_rng(1).uniform(-1.0, 10.0, 200)
    first = [pat.reference(float(t)) for t in ts]
    again = [pat.reference(float(t)) for t in ts[::-1]][::-1]
    assert first == again
    assert pat.reference(-0.3) == (pat.initial_angle, True)


def test_required_torque_has_margin():
    pat = GaitPattern()
    ts = np.arange(0.0, 4.0, 1e-4)
    tau = required_torque(pat, ts)
    peak = float(np.max(np.abs(tau)))
    stance = np.array([pat.reference(t)[1] for t in ts])
    logger.info("peak required torque: %.2f N m (stance %.2f, swing %.2f)", peak,
                np.max(np.abs(tau[stance])), np.max(np.abs(tau[~stance])))
    assert peak < 90.0                         # 25 N m left for disturbance and variation
    assert peak == pytest.approx(81.8, abs=0.5)
    assert np.max(np.abs(tau[~stance])) < 40.0
    # still feasible with the largest Table 2 damping and inertia
    worst = KneePlantConfig(J_stance=0.037462, B_stance=84.397, J_swing=0.0069679,
                            B_swing=5.7227)
    assert np.max(np.abs(required_torque(pat, ts, worst))) < 90.0


def test_required_torque_matches_hand_value():
    # at mid-stance (s = 0.5): theta = 12 deg, theta' = 0, theta'' = -2 pi^2 A / T^2
    pat = GaitPattern()
    a = math.radians(7.0)
    tau = required_torque(pat, [0.5])[0]
    expected = 0.036548 * (-2 * math.pi ** 2 * a) - 70.5 * 9.81 * 0.457 * math.sin(
        math.radians(12.0))
    assert tau == pytest.approx(expected, rel=1e-12)


# ---------------------------------------------------------------------------- CSV
def test_csv_round_trip(tmp_path):
    pat = GaitPattern()
    times = np.arange(0.0, 4.0, 2e-3)
    path = tmp_path / "gait.csv"
    pat.to_csv(path, times)
    back = GaitPattern.from_csv(path)
    assert back.is_table
    th0, st0 = pat.sample(times)
    th1, st1 = back.sample(times)
    assert np.array_equal(th0, th1) and np.array_equal(st0, st1)
    # linear interpolation between rows, phase held from the previous row
    mid = times[:-1] + 1e-3
    th_mid, st_mid = back.sample(mid)
    assert np.allclose(th_mid, 0.5 * (th0[:-1] + th0[1:]), rtol=0, atol=1e-15)
    assert np.array_equal(st_mid, st0[:-1])
    assert np.max(np.abs(th_mid - pat.sample(mid)[0])) < 1e-5
    # before the first row and after the last row: held
    assert back.reference(-1.0) == (th0[0], bool(st0[0]))
    assert back.reference(100.0) == (th0[-1], bool(st0[-1]))
    assert back.initial_angle == th0[0]
    assert GaitPattern(GaitConfig(csv_path=str(path))).reference(1.001) == back.reference(1.001)


def test_csv_free_column_order_and_extra_columns(tmp_path):
    path = tmp_path / "g.csv"
    path.write_text("stance, note ,time,theta_ref\n1,a,0.0,0.1\n\n0,b,1.0,0.3\ntrue,c,2.0,0.2\n")
    pat = GaitPattern.from_csv(path)
    assert pat.reference(0.5) == (pytest.approx(0.2, abs=1e-15), True)
    assert pat.reference(1.5) == (pytest.approx(0.25, abs=1e-15), False)
    assert pat.reference(2.5) == (0.2, True)
    assert pat.derivatives(0.5) == (pytest.approx(0.2), pytest.approx(0.2), 0.0)
    assert pat.switching_times(10.0) == [1.0, 2.0]


@pytest.mark.parametrize("text,pattern", [
    ("time,theta_ref\n0,0.1\n", r"missing column 'stance'"),
    ("t,theta_ref,stance\n0,0.1,1\n", r"missing column 'time'"),
    ("time,theta_ref,stance\n0,0.1,1\n0.5,0.1,1\n0.5,0.2,1\n",
     r"line 4, column 'time': 0\.5 does not increase"),
    ("time,theta_ref,stance\n0,0.1,1\n1.0,0.1,1\n0.9,0.2,1\n",
     r"line 4, column 'time': 0\.9 does not increase"),
    ("time,theta_ref,stance\n0,0.1,1\n1,nan,1\n", r"line 3, column 'theta_ref': value 'nan'"),
    ("time,theta_ref,stance\n0,0.1,1\nNaN,0.2,1\n", r"line 3, column 'time': value 'NaN'"),
    ("time,theta_ref,stance\n0,abc,1\n", r"line 2, column 'theta_ref': 'abc' is not a number"),
    ("time,theta_ref,stance\n0,0.1,2\n", r"line 2, column 'stance': 2\.0; expected 1"),
    ("time,theta_ref,stance\n0,0.1\n", r"line 2 has no value in column 'stance'"),
    ("time,theta_ref,stance\n", r"no data row"),
    ("", r"empty file"),
])
def test_bad_csv_messages(tmp_path, text, pattern):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=pattern) as info:
        GaitPattern.from_csv(path)
    assert "bad.csv" in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(ValueError, match=r"nope\.csv.*cannot be read"):
        GaitPattern.from_csv(tmp_path / "nope.csv")


@pytest.mark.parametrize("override,pattern", [
    ({"stance_duration": 0.0}, r"stance_duration = 0\.0: expected a value >= 0\.05 s, the minimum"),
    ({"stance_duration": 1e-300}, r"stance_duration = 1e-300: expected a value >= 0\.05 s"),
    ({"swing_duration": 1e9}, r"swing_duration = 1000000000\.0: expected a value <= 100\.0 s, the maximum"),
    ({"swing_duration": float("nan")}, r"swing_duration = nan"),
    ({"swing_bump": float("inf")}, r"swing_bump = inf: expected a finite number \(rad\)"),
    ({"base_angle": 7.0}, r"base_angle = 7\.0: expected a value <= 2\.61"),
    ({"start_in_stance": "yes"}, r"start_in_stance = 'yes': expected a bool"),
])
def test_config_validation(override, pattern):
    with pytest.raises(ValueError, match=pattern):
        GaitPattern(GaitConfig(**override))


def test_to_csv_rejects_bad_times(tmp_path):
    with pytest.raises(ValueError, match="strictly increasing"):
        GaitPattern().to_csv(tmp_path / "x.csv", [0.0, 0.0])


# ---------------------------------------------------------------------------- bounds, files


def test_dev_zero_is_refused_instead_of_read_forever():
    """/dev/zero made the pattern read without end, its memory growing without bound."""
    with within(5), pytest.raises(ValueError, match=r"/dev/zero.*not a regular file"):
        GaitPattern.from_csv("/dev/zero")


def test_fifo_is_refused_instead_of_blocking(tmp_path):
    """A FIFO nobody writes blocked the open forever."""
    fifo = tmp_path / "pattern.csv"
    os.mkfifo(fifo)
    with within(5), pytest.raises(ValueError, match=r"pattern\.csv.*not a regular file"):
        GaitPattern(GaitConfig(csv_path=str(fifo)))


def test_directory_and_oversized_file_are_refused(tmp_path):
    with pytest.raises(ValueError, match="not a regular file"):
        GaitPattern.from_csv(tmp_path)
    big = tmp_path / "big.csv"
    with open(big, "wb") as fh:
        fh.write(b"time,theta_ref,stance\n")
        fh.truncate(MAX_CSV_BYTES + 1)
    with within(5), pytest.raises(ValueError, match=r"big\.csv'?: 16777217 bytes, more than the 16777216"):
        GaitPattern.from_csv(big)


def test_a_file_at_the_size_limit_is_read(tmp_path):
    path = tmp_path / "limit.csv"
    rows = [b"time,theta_ref,stance,note\n"] + [b"%d,%r,%d,%s\n" % (k, 0.1 + 0.1 * (k % 2), k % 2 == 0, b"x" * 100000)
                                                 for k in range(150)]
    text = b"".join(rows)
    with open(path, "wb") as fh:
        fh.write(text + b"\n" * (MAX_CSV_BYTES - len(text)))
    assert os.path.getsize(path) == MAX_CSV_BYTES
    with within(5):
        pattern = GaitPattern.from_csv(path)
    assert pattern.reference(0.5) == (pytest.approx(0.15), True)
    bad = tmp_path / "field.csv"
    bad.write_text("time,theta_ref,stance\n" + "1" * 200000 + ",0.1,1\n")
    with pytest.raises(ValueError, match=r"field\.csv'?: line 2: not a CSV row"):
        GaitPattern.from_csv(bad)


@pytest.mark.parametrize("name", sorted(GAIT_BOUNDS))
def test_every_parameter_at_its_bounds_gives_a_pattern_in_bounded_time(name):
    lo, hi, _ = GAIT_BOUNDS[name]
    for value in (lo, hi):
        with within(5):
            pattern = GaitPattern(GaitConfig(**{name: value}))
            for k in range(1000):
                theta, _ = pattern.reference(k * 1e-3 * 997.0)
                assert math.isfinite(theta)


def test_pattern_fmu_declares_and_enforces_the_bounds(tmp_path):
    s = GaitPatternSlave(instance_name="g")
    s.mirror_to_python_logging = False
    svs = {sv.get("name"): sv for sv in s.to_xml().find("ModelVariables")}
    for name, (lo, hi, _) in GAIT_BOUNDS.items():
        assert float(svs[name][0].get("min")) == lo and float(svs[name][0].get("max")) == hi, name
    assert float(svs["preview_s"][0].get("min")) > 0 and float(svs["preview_s"][0].get("max")) == 1.0
    s.set_real([s.value_reference("stance_duration")], [1e-300])
    msg = [m.msg for m in s.log_queue if m.status >= 2][-1]
    assert "'stance_duration' = 1e-300 refused: below the minimum 0.05" in msg, msg


def test_pattern_fmu_refuses_a_fifo_with_a_message(tmp_path):
    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)
    s = GaitPatternSlave(instance_name="g")
    s.mirror_to_python_logging = False
    s.set_string([s.value_reference("csv_path")], [str(fifo)])
    with within(5):
        s.setup_experiment(0.0, None, None)
        s.enter_initialization_mode()
        s.exit_initialization_mode()
    errors = [m.msg for m in s.log_queue if m.status >= 2]
    assert any("not a regular file" in m for m in errors), errors
