"""Phase models, ZOH discretisation and the per-sample filter runtime."""

import json
import math
import pickle

import numpy as np
import pytest
from scipy import signal

from gacpp.core.filters import Filter, SwitchedFilter, normalize
from gacpp.core.models import TABLE2, PhaseModel, discretize, phase_models


@pytest.mark.parametrize("phase", ["stance", "swing"])
@pytest.mark.parametrize("Ts", [2.5e-4, 1e-3, 2e-3])
def test_zoh_matches_scipy(phase, Ts):
    J, B = TABLE2[phase]["J"][0], TABLE2[phase]["B"][0]
    m = discretize(PhaseModel(J, B), Ts)
    num, den, _ = signal.cont2discrete(([1.0], [J, B, 0.0]), Ts, method="zoh")
    num = np.squeeze(num)
    np.testing.assert_allclose(den, m.den, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(num, m.num, rtol=1e-9, atol=1e-18)


def test_sampling_zeros_of_the_paper():
    models = phase_models(1e-3)
    assert models["stance"].sampling_zero == pytest.approx(-0.508, abs=5e-4)
    assert models["swing"].sampling_zero == pytest.approx(-0.7215, abs=5e-4)
    mean = models["mean"]
    assert mean.J == pytest.approx(0.5 * (0.036548 + 0.0049783))
    assert mean.B == pytest.approx(0.5 * (76.587 + 4.91))


def test_sampling_zero_moves_towards_minus_one():
    base = discretize(PhaseModel(0.036548, 76.587), 1e-3).sampling_zero
    assert discretize(PhaseModel(0.036548, 76.587), 2.5e-4).sampling_zero < base  # faster sampling
    assert discretize(PhaseModel(0.07, 76.587), 1e-3).sampling_zero < base  # more inertia
    assert discretize(PhaseModel(0.036548, 40.0), 1e-3).sampling_zero < base  # less damping
    assert discretize(PhaseModel(0.036548, 76.587), 1e-5).sampling_zero == pytest.approx(-1.0, abs=0.01)


@pytest.mark.parametrize("bad", [dict(J=0.0, B=1.0), dict(J=1.0, B=-1.0), dict(J=math.nan, B=1.0)])
def test_phase_model_rejects_bad_values(bad):
    with pytest.raises(ValueError, match="must be a finite number > 0"):
        PhaseModel(**bad)


def test_bad_sampling_period():
    with pytest.raises(ValueError, match="Ts must be"):
        discretize(PhaseModel(1.0, 1.0), 0.0)


def _random_filter(rng, nb, na):
    b = rng.normal(size=nb)
    poles = rng.uniform(-0.9, 0.9, size=na - 1)
    a = np.poly(poles)
    return b, a


def test_filter_matches_lfilter_and_chunks():
    rng = np.random.default_rng(1)
    b, a = _random_filter(rng, 5, 4)
    x = rng.normal(size=500)
    f = Filter(b, 2.0 * a)  # normalisation by a[0]
    y = [f.step(v) for v in x[:200]]
    state = json.loads(json.dumps(f.get_state()))
    g = Filter(b, 2.0 * a)
    g.set_state(state)
    y += [g.step(v) for v in x[200:]]
    np.testing.assert_allclose(y, signal.lfilter(b, 2.0 * a, x), rtol=1e-12, atol=1e-12)


def test_switched_filter_single_phase_equals_lfilter():
    rng = np.random.default_rng(2)
    b, a = _random_filter(rng, 3, 5)
    x = rng.normal(size=300)
    f = SwitchedFilter([b], [a])
    np.testing.assert_allclose([f.step(v, 0) for v in x], signal.lfilter(b, a, x), rtol=1e-12, atol=1e-12)


def _phase_sequence(n, period=37):
    return [(k // period) % 2 for k in range(n)]


def test_serial_switching_keeps_memory_and_switches_coefficients():
    """After each switch the output is lfilter with the new coefficients, started from the
    switched filter's own past inputs and outputs (scipy.signal.lfiltic)."""
    rng = np.random.default_rng(3)
    (b0, a0), (b1, a1) = _random_filter(rng, 4, 3), _random_filter(rng, 3, 4)
    x = rng.normal(size=400)
    phases = _phase_sequence(len(x))
    f = SwitchedFilter([b0, b1], [a0, a1], "serial")
    y = np.array([f.step(v, p) for v, p in zip(x, phases)])
    nb, na = 4, 4  # padded orders
    bs = [np.pad(b0, (0, nb - 4)), np.pad(b1, (0, nb - 3))]
    as_ = [np.pad(a0, (0, na - 3)), np.pad(a1, (0, na - 4))]
    starts = [0] + [k for k in range(1, len(x)) if phases[k] != phases[k - 1]] + [len(x)]
    for s, e in zip(starts[:-1], starts[1:]):
        p = phases[s]
        past_y = y[max(0, s - 3):s][::-1]
        past_x = x[max(0, s - 3):s][::-1]
        zi = signal.lfiltic(bs[p], as_[p], past_y, past_x) if s else np.zeros(3)
        ref, _ = signal.lfilter(bs[p], as_[p], x[s:e], zi=zi)
        np.testing.assert_allclose(y[s:e], ref, rtol=1e-10, atol=1e-10)


def test_parallel_switching_selects_outputs_of_independent_filters():
    rng = np.random.default_rng(4)
    (b0, a0), (b1, a1) = _random_filter(rng, 4, 3), _random_filter(rng, 3, 4)
    x = rng.normal(size=400)
    phases = _phase_sequence(len(x))
    f = SwitchedFilter([b0, b1], [a0, a1], "parallel")
    y = np.array([f.step(v, p) for v, p in zip(x, phases)])
    refs = [signal.lfilter(b0, a0, x), signal.lfilter(b1, a1, x)]
    np.testing.assert_allclose(y, np.choose(phases, refs), rtol=1e-10, atol=1e-10)
    g = SwitchedFilter([b0, b1], [a0, a1], "serial")
    ys = np.array([g.step(v, p) for v, p in zip(x, phases)])
    assert np.max(np.abs(ys - y)) > 1e-3  # the two schemes differ after a switch
    np.testing.assert_allclose(ys[:37], y[:37], rtol=1e-12)  # but not before


def test_switched_state_roundtrip_bit_identical():
    rng = np.random.default_rng(5)
    (b0, a0), (b1, a1) = _random_filter(rng, 4, 3), _random_filter(rng, 3, 4)
    x = rng.normal(size=200)
    phases = _phase_sequence(len(x))
    for sw in ("serial", "parallel"):
        f = SwitchedFilter([b0, b1], [a0, a1], sw)
        ref = [f.step(v, p) for v, p in zip(x, phases)]
        g = SwitchedFilter([b0, b1], [a0, a1], sw)
        out = [g.step(v, p) for v, p in zip(x[:90], phases[:90])]
        h = SwitchedFilter([b0, b1], [a0, a1], sw)
        h.set_state(pickle.loads(pickle.dumps(json.loads(json.dumps(g.get_state())))))
        out += [h.step(v, p) for v, p in zip(x[90:], phases[90:])]
        assert out == ref


def test_filter_validation_messages():
    with pytest.raises(ValueError, match="den\\[0\\] must be non-zero"):
        normalize([1.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="finite"):
        normalize([math.nan], [1.0])
    with pytest.raises(ValueError, match="switching must be one of"):
        SwitchedFilter([[1.0]], [[1.0]], "sideways")
