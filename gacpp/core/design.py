"""Design of the GACPP filters: Q filter, allowance filter, DOB filters, feedforward, PD.

All transfer functions are returned as ``(num, den)`` tuples in ascending powers of ``z^-1``.

Disturbance observer, cancelled realisation
-------------------------------------------
The DOB of the paper acts on the adjusted output ``theta_hat = theta + Psi u`` and inverts
``Ga = Gn + Psi``.  Substituting ``theta_hat`` gives an estimate that does not contain ``Psi``::

    d_hat = Q Ga^-1 (theta_hat - Ga u) = Q Ga^-1 (theta - Gn u)
          = [Q Ao / Ba] theta  -  [Q Bo / Ba] u                    (Ga = Ba / Ao)

Both filters are stable and contain no integrator: the common ``Ao`` (with its pole at z = 1) is
cancelled analytically ("pole-zero cancellation in advance", paper Sec. 3.1).  ``Psi`` itself is
never run on ``u`` for control: it integrates ``u`` without bound.

``Ba(z) = c1 z + c0`` is the numerator of ``Ga``:

* conventional DOB (no allowance filter): ``Ba = Bo = b1 z + b0``, zero at the sampling zero;
* paper allowance filter, ``Psi = alpha0 b0 / Ao`` (eq. 5): ``Ba = b1 z + (1 + alpha0) b0``;
  ``alpha0 = -1`` moves the zero to the origin;
* DC-matched allowance filter, ``Psi = b0 (z - 1) / Ao = b0 / (z - p)``: ``Ba = (b1 + b0) z``;
  the zero is at the origin too and ``Ga(1)`` keeps the DC gain of ``Gn`` (algorithm notes, sec. 4).

With the real plant equal to the nominal one, ``theta = G (u_c + (1 - Q Bo / Ba) d)``: the
residual ``Zd / G = 1 - Q Bo / Ba`` is ``1 - Q`` for the conventional DOB (zero at DC), ``-b0/b1``
at DC for the paper's allowance filter and zero at DC for the DC-matched one.

Feedforward (``G*`` choice)
---------------------------
``Ff = G* Gclosed^-1`` with ``Gclosed = G Cfb / (1 + G Cfb)``.  ``Gclosed^-1`` is improper and has
poles at the sampling zero and at the PD zero.  We choose the zero-phase-error tracking target::

    G*(z) = Bo(z) Bo(1/z) / (b1 + b0)^2        (real, positive frequency response, G*(1) = 1)

which replaces the inverse of the sampling-zero factor by its reversed polynomial (Tomizuka's
ZPETC).  In powers of ``z^-1``, with ``Gn = z^-1 (b1 + b0 z^-1) / Ao`` and ``Cfb = k0 + k1 z^-1``::

    Ff = z^2 (b0 + b1 z^-1) (Ao + z^-1 (b1 + b0 z^-1) Cfb) / ((b1 + b0)^2 Cfb)

Its only poles are
the origin and the PD zero ``Kd / (Kp Ts + Kd)`` (0.5 at the paper's gains and 1 kHz) — stable and
far from z = -1 for ``Kp > 0``.  ``Kp = 0`` (allowed) puts the PD zero at z = 1; there
``Ao + z^-1 Bo Cfb`` vanishes too (``Ao(1) = 0``, ``Cfb(1) = Kp = 0``), so the pole is cancelled
and ``Ff`` stays bounded, but only as far as the rounding of the two factors agrees: a marginal
cancellation, not a margin (on a 20 s sine reference its output equals that of ``Kp = 1e-6`` to
1e-5 rad).  It needs the reference two samples ahead: the controller uses the pattern's
``theta_ref_preview`` when the master connects it (``ff_preview``, on by default); without it the
two-sample preview is obtained by polynomial extrapolation of the past references (order 3 by
default: error ``O(Ts^4 theta''''``), about 1e-9 rad on the default gait).
``ff_extrapolation = -1`` uses the reference delayed by two samples instead (exactly causal, two
samples of lag).

A known transport delay (``loop_delay``)
----------------------------------------
A master that steps the plant on the torque of the previous communication step (Jacobi: fmpy's
container, libcosim, ecos), or a bus cycle the design should know of, puts ``z^-d`` between the
command and the knee: the loop's plant is ``z^-d G``. With ``delay = d`` the design takes it as
part of the nominal model, ``Gd = z^-d Gn``:

* DOB: ``d_hat = Q Ga^-1 (theta - z^-d Gn u)``, i.e. ``F_theta = Q Ao / Ba`` as before and
  ``F_u = z^-d Q Bo / Ba``: the torque's path is delayed by d samples. On the nominal delayed
  plant, ``theta = Gn (z^-d u + dist)``, the estimate is ``d_hat = Q (Bo / Ba) dist`` as
  without delay, whatever ``u``: the observer's loop through ``u`` opens, as in a Smith
  predictor. (With ``d = 0`` on a delayed
  plant, ``1 - F_u`` has ``1 - Q (1 - z^-1)`` in it: within Q's band the DOB inverts the
  delay, which tracks well at low frequencies but leaves little margin: on the walkon plant,
  which has one sample of delay already, one more makes the loop unstable.)
* Feedforward: ``Gclosed = z^-d Gn Cfb / (1 + z^-d Gn Cfb)`` and the same ``G*``::

      Ff = z^(2+d) (b0 + b1 z^-1) (Ao + z^-(1+d) (b1 + b0 z^-1) Cfb) / ((b1 + b0)^2 Cfb)

  which needs the reference ``2 + d`` samples ahead: from the present reference extrapolated
  ``2 + d`` samples, or from the preview (two samples ahead) extrapolated ``d`` samples further
  (same order, ``ff_extrapolation``). The tracking target stays ``G*``, without d samples of
  lag. The PD is unchanged.

``d = 0`` is the design above, coefficient for coefficient.
"""

from __future__ import annotations

import math
from math import comb
from types import MappingProxyType
from typing import Sequence

from gacpp.core.models import DiscreteModel, check_sampling_period

__all__ = [
    "MESSAGES",
    "ALLOWANCE_FORMS",
    "check_model",
    "Q_METHODS",
    "relative_degree",
    "q_filter",
    "allowance_numerator",
    "allowance_filter",
    "dob_filters",
    "extrapolation_coefficients",
    "feedforward",
    "pd_filter",
    "pd_zero",
    "polymul",
    "convolve",
    "delayed",
    "feedforward_pair",
]

#: The refusals of parameter combinations that only the design can judge, as printf formats
#: (``%s`` takes the ``repr`` of a number, as the C model's ``cs_num`` writes it): the design
#: raises ``ValueError(MESSAGES[key] % args)``; the C controller has each as ``#define
#: MSG_<KEY>`` word for word (fmu_src/native/GacppControllerC/gacpp_controller.c, compared by
#: tests/test_parameters.py). ``gacpp.core.parameters`` re-exports them.
MESSAGES = MappingProxyType({
    "dither": "dither_amplitude must be in [0, tau_max = %s] N m, got %s",
    "gains": "Kp and Kd cannot both be 0",
    "pd_gain": "Kd=%s over Ts=%s s gives the PD a gain Kd/Ts that is not finite (k0=%s): Ts is too small for this Kd",
    "nyquist": "q_cutoff_hz must be > 0 and below the Nyquist frequency %g Hz (Ts = %g s), got %s",
    "q_order": "q_order must be an integer from 1 to 8, got %s",
    "q_rel_degree": "q_rel_degree must be an integer from 0 to q_order=%d, got %s",
    "q_digits": "Q filter (q_order=%d, q_cutoff_hz=%s, Ts=%s) cannot be represented by coefficients in powers of "
                "z^-1: they lose every digit of its DC gain (Ts / tau = %.3g is too small for this order)",
    "q_degree": "Q filter (q_order=%d, q_rel_degree=%d, q_discretization='%s') has discrete relative degree %d; at "
                "least 1 is needed so that Q Ga^-1 is proper and the u-path of the DOB is strictly proper (no "
                "algebraic loop)",
    "q_proper": "Q must have a discrete relative degree of at least 1 (its first numerator coefficient 0)",
    "alpha0": "alpha0=%s puts the zero of Ga at %.4g, on or outside the unit circle: its inverse in the DOB would be "
              "unstable",
    "model": "the %s model (J=%s, B=%s) has no ZOH model at Ts=%s with finite b1 > 0, b0 >= 0 and 0 <= p < 1 "
             "(got b1=%s, b0=%s, p=%s): B/J is out of the range double precision resolves at this Ts",
    "model_fit": "the %s model (J=%s, B=%s) needs a %s filter of %d and %d coefficients, longer than the %d and %d "
                 "the design made at initialisation (a model whose b0 is 0 has shorter filters)",
})

#: Allowance-filter forms: ``None`` (conventional DOB), the paper's eq. (5), DC-matched.
ALLOWANCE_FORMS = (None, "paper", "dc")
#: Discretisation methods offered for Q.
Q_METHODS = ("zoh", "tustin")

TF = tuple[tuple[float, ...], tuple[float, ...]]


def check_model(model: DiscreteModel, name: str) -> DiscreteModel:
    """``model`` itself, or ValueError (:data:`MESSAGES` ``model``) when its ZOH coefficients are
    not those of a damped double integrator: finite, ``b1 > 0``, ``b0 >= 0``, ``0 <= p < 1``
    (a B/J so small that ``exp(-B Ts / J)`` rounds to 1, or that B/J underflows, leaves none)."""
    b1, b0, p = model.b1, model.b0, model.p
    if not (math.isfinite(b1) and math.isfinite(b0) and b1 > 0.0 and b0 >= 0.0 and 0.0 <= p < 1.0):
        raise ValueError(MESSAGES["model"] % (name, repr(model.J), repr(model.B), repr(model.Ts), repr(b1), repr(b0),
                                              repr(p)))
    return model


def convolve(a: Sequence[float], v: Sequence[float]) -> list[float]:
    """``numpy.convolve(a, v)`` in plain floats, in its order of operations: the longer operand
    first, each output a sum ascending from 0.0 (the C controller repeats it)."""
    if len(v) > len(a):
        a, v = v, a
    na, nv = len(a), len(v)
    out = []
    for k in range(na + nv - 1):
        acc = 0.0
        j = k - nv + 1 if k >= nv else 0
        for i in range(j, k + 1 if k < na else na):
            acc += a[i] * v[k - i]
        out.append(acc)
    return out


def polymul(*polys: Sequence[float]) -> tuple[float, ...]:
    """Product of polynomials given in ascending powers of ``z^-1`` (plain floats, so that the
    nominal models can change between samples: :meth:`GacppController.set_nominal`)."""
    out = [0.0 + float(c) for c in polys[0]] if polys else [1.0]  # numpy.convolve([1.0], p)
    for p in polys[1:]:
        out = convolve(out, [float(c) for c in p])
    return tuple(out)


def _trim_trailing(p: Sequence[float]) -> tuple[float, ...]:
    p = list(p)
    while len(p) > 1 and p[-1] == 0.0:
        p.pop()
    return tuple(p)


def relative_degree(num: Sequence[float], den: Sequence[float], rtol: float = 1e-12) -> int:
    """Relative degree of a discrete transfer function given in powers of ``z^-1``.

    It is the number of leading numerator coefficients that are zero (relative to the largest
    coefficient, ``rtol``) minus those of the denominator.
    """

    def leading_zeros(p: Sequence[float]) -> int:
        scale = max(abs(v) for v in p) or 1.0
        for i, v in enumerate(p):
            if abs(v) > rtol * scale:
                return i
        return len(p)

    return leading_zeros(num) - leading_zeros(den)


def q_filter(
    cutoff_hz: float,
    Ts: float,
    order: int = 3,
    rel_degree: int = 2,
    method: str = "zoh",
) -> TF:
    """Binomial low-pass Q filter, discretised.

    ``Q(s) = sum_{k=0}^{n-r} C(n, k) (tau s)^k / (tau s + 1)^n`` with ``tau = 1 / (2 pi cutoff)``;
    for ``n = 3, r = 2`` this is the common ``(3 tau s + 1) / (tau s + 1)^3``.  Its first ``r - 1``
    derivatives of the step response match 1, so ``1 - Q`` rises as ``s^(n - r + 1)``.

    Parameters
    ----------
    cutoff_hz : float
        Cut-off frequency [Hz], ``0 < cutoff_hz < 1 / (2 Ts)``.
    Ts : float
        Sampling period [s].
    order : int
        Denominator order ``n >= 1``.
    rel_degree : int
        Continuous relative degree ``r``, ``0 <= r <= n``.
    method : {"zoh", "tustin"}
        Discretisation.  The *discrete* relative degree is what counts: ``Q Ga^-1`` is proper and
        the u-path ``Q Bo / Ba`` strictly proper only if it is at least 1 (ZOH gives 1 for any
        ``r >= 1``; Tustin gives 0 and is refused).

    Raises
    ------
    ValueError
        Naming the parameter, for a cut-off at or above Nyquist, a bad order, or a discrete
        relative degree below 1.
    """
    Ts = check_sampling_period(Ts)
    cutoff_hz = float(cutoff_hz)
    nyquist = 0.5 / Ts
    if not math.isfinite(cutoff_hz) or cutoff_hz <= 0.0 or cutoff_hz >= nyquist:
        raise ValueError(MESSAGES["nyquist"] % (nyquist, Ts, repr(cutoff_hz)))
    if int(order) != order or order < 1 or order > 8:
        raise ValueError(MESSAGES["q_order"] % repr(order))
    if int(rel_degree) != rel_degree or rel_degree < 0 or rel_degree > order:
        raise ValueError(MESSAGES["q_rel_degree"] % (order, repr(rel_degree)))
    if method not in Q_METHODS:
        raise ValueError(f"q_discretization must be one of {Q_METHODS}, got {method!r}")
    order, rel_degree = int(order), int(rel_degree)
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    x = Ts / tau
    num, den = (_binomial_tustin if method == "tustin" else _binomial_zoh)(order, rel_degree, x)
    # clean numerically zero terms
    scale = max(abs(v) for v in num) or 1.0
    num = [0.0 if abs(v) < 1e-13 * scale else v for v in num]
    # exact unit DC gain of the coefficients as stored (ZOH keeps it analytically; remove rounding)
    total = _sum(num)
    gain = _sum(den) / total if total != 0.0 else math.inf
    if not (math.isfinite(gain) and gain > 0.0):
        raise ValueError(MESSAGES["q_digits"] % (order, repr(cutoff_hz), repr(Ts), x))
    num = [v * gain for v in num]
    rd = relative_degree(num, den)
    if rd < 1:
        raise ValueError(MESSAGES["q_degree"] % (order, rel_degree, method, rd))
    a0 = den[0]
    return tuple(v / a0 for v in num), tuple(v / a0 for v in den)


# The discretisations of the binomial Q below are written in plain floats, loop by loop, so that
# the C controller (fmu_src/native/GacppControllerC/gacpp_controller.c) repeats them operation
# for operation and gets the same coefficients bit for bit.  In normalised time (sigma = tau s,
# step x = Ts / tau) Q is N(sigma) / (sigma + 1)^n, N = sum_{k <= n - r} C(n, k) sigma^k.

def _sum(values: Sequence[float]) -> float:
    """Left-to-right sum (the order the C port uses)."""
    acc = 0.0
    for v in values:
        acc += v
    return acc


def _exp_tail(k: int, x: float) -> float:
    """``sum_{j > k} x^j / j!`` (positive terms, no cancellation), for ``0 < x < pi``."""
    t = 1.0
    for j in range(1, k + 2):
        t = t * x / j
    s = 0.0
    j = k + 1
    while j < 400:
        s += t
        j += 1
        t = t * x / j
        if t <= 1e-17 * s:
            s += t
            break
    return s


def _binomial_zoh(n: int, r: int, x: float) -> tuple[list[float], list[float]]:
    """Exact ZOH of the binomial Q through its Jordan form; ``(num, den)`` in powers of ``z^-1``.

    Partial fractions: ``N(w - 1) = sum_j nu_j w^j`` (``w = sigma + 1``, exact integers) gives
    ``Q = D + sum_l c_l / w^(n - l)``, the output of the Jordan chain ``xi' = (N - I) xi + e_n u``
    (``N`` the upper shift). Its ZOH is ``Phi = exp(x (N - I)) = p exp(x N)``, ``p = e^-x``
    (``Phi[l, l + k] = p x^k / k!``), and ``Gamma[l] = int_0^x e^-s s^(n-1-l) / (n-1-l)! ds =
    p sum_{j > n-1-l} x^j / j!``. The impulse response ``h_0 = D``, ``h_k = c Phi^(k-1) Gamma``
    times the denominator ``(1 - p z^-1)^n`` gives the numerator.
    """
    m = n - r
    nu = [sum(comb(n, k) * comb(k, j) * (-1) ** (k - j) for k in range(j, m + 1)) for j in range(m + 1)]
    d = float(nu[n]) if m == n else 0.0
    c = [float(nu[i]) if i <= m else 0.0 for i in range(n)]
    p = math.exp(-x)
    phi = []
    t = 1.0
    for k in range(n):
        phi.append(p * t)
        t = t * x / (k + 1)
    v = [p * _exp_tail(n - 1 - i, x) for i in range(n)]
    h = [d]
    for _ in range(n):
        acc = 0.0
        for i in range(n):
            acc += c[i] * v[i]
        h.append(acc)
        w = []
        for i in range(n):
            acc = 0.0
            for k in range(i, n):
                acc += phi[k - i] * v[k]
            w.append(acc)
        v = w
    den = [comb(n, i) * (-p) ** i for i in range(n + 1)]
    num = []
    for j in range(n + 1):
        acc = 0.0
        for i in range(j + 1):
            acc += den[i] * h[j - i]
        num.append(acc)
    return num, den


def _binomial_tustin(n: int, r: int, x: float) -> tuple[list[float], list[float]]:
    """Tustin of the binomial Q: ``sigma = (2 / x) (1 - z^-1) / (1 + z^-1)``, times ``(1 + z^-1)^n``."""
    kappa = 2.0 / x
    num = [0.0] * (n + 1)
    den = [0.0] * (n + 1)
    for k in range(n + 1):
        # (1 - z^-1)^k (1 + z^-1)^(n - k): exact integers
        poly = [sum(comb(k, i) * (-1) ** i * comb(n - k, j - i) for i in range(max(0, j - n + k), min(j, k) + 1))
                for j in range(n + 1)]
        coef = comb(n, k) * kappa ** k
        for j in range(n + 1):
            den[j] += coef * poly[j]
            if k <= n - r:
                num[j] += coef * poly[j]
    return num, den


def allowance_numerator(model: DiscreteModel, form: str | None, alpha0: float = -1.0) -> tuple[float, float]:
    """Coefficients ``(c1, c0)`` of ``Ba(z) = c1 z + c0``, the numerator of ``Ga = Gn + Psi``.

    Raises ValueError for an unknown form, or when the zero ``-c0/c1`` lies on or outside the
    unit circle (the DOB's inverse model would be unstable).
    """
    if form not in ALLOWANCE_FORMS:
        raise ValueError(f"allowance must be one of {ALLOWANCE_FORMS}, got {form!r}")
    alpha0 = float(alpha0)
    if not math.isfinite(alpha0):
        raise ValueError(f"alpha0 must be finite, got {alpha0!r}")
    b1, b0 = model.b1, model.b0
    if form is None:
        c1, c0 = b1, b0
    elif form == "paper":
        c1, c0 = b1, (1.0 + alpha0) * b0
    else:
        c1, c0 = b1 + b0, 0.0
    zero = -c0 / c1 if c0 else 0.0
    if abs(zero) >= 1.0:
        raise ValueError(MESSAGES["alpha0"] % (repr(alpha0), zero))
    return c1, c0


def delayed(tf: TF, delay: int) -> TF:
    """``z^-delay tf``: the numerator behind ``delay`` zeros (``tf`` itself for 0)."""
    if delay == 0:
        return tf
    num, den = tf
    return (0.0,) * delay + tuple(num), tuple(den)


def allowance_filter(model: DiscreteModel, form: str | None, alpha0: float = -1.0, delay: int = 0) -> TF:
    """The allowance filter ``Psi`` itself (used for analysis and the ``theta_hat`` diagnostic),
    on the torque delayed by ``delay`` samples (``z^-delay Psi``, see :func:`dob_filters`).

    ``paper``: ``alpha0 b0 / Ao`` (contains the integrator of ``Ao``); ``dc``: ``b0 / (z - p)``;
    ``None``: zero.
    """
    allowance_numerator(model, form, alpha0)  # validation
    if form is None:
        return (0.0,), (1.0,)
    if form == "paper":
        return delayed(((0.0, 0.0, float(alpha0) * model.b0), model.Ao), delay)
    return delayed(((0.0, model.b0), (1.0, -model.p)), delay)


def dob_filters(model: DiscreteModel, q: TF, form: str | None, alpha0: float = -1.0,
                delay: int = 0) -> tuple[TF, TF]:
    """The two filters of the cancelled DOB: ``(F_theta, F_u)`` with ``d_hat = F_theta theta - F_u u``.

    ``F_theta = Q Ao / Ba`` (proper, needs relative degree of Q >= 1) and ``F_u = z^-delay Q Bo /
    Ba`` (strictly proper); for the conventional DOB ``Bo / Ba = 1`` exactly, so ``F_u = z^-delay
    Q``. ``delay`` is the loop's transport delay in samples: the nominal model is ``z^-delay Gn``
    (see the module docstring).
    """
    q_num, q_den = q
    if relative_degree(q_num, q_den) < 1 or q_num[0] != 0.0:
        raise ValueError(MESSAGES["q_proper"])
    c1, c0 = allowance_numerator(model, form, alpha0)
    ba = _trim_trailing((c1, c0))
    # Q Ao / Ba: the z of Ga^-1 = z Ao(z^-1) / Ba(z^-1) is absorbed by Q's leading zero
    f_theta = (polymul(q_num[1:], model.Ao), polymul(q_den, ba))
    if form is None:
        f_u = (tuple(q_num), tuple(q_den))
    else:
        f_u = (polymul(q_num, model.Bo), polymul(q_den, ba))
    return f_theta, delayed(f_u, delay)


def pd_filter(Kp: float, Kd: float, Ts: float) -> tuple[float, float]:
    """PD with backward difference, ``Cfb = Kp + Kd (1 - z^-1) / Ts``, as ``(k0, k1)`` of ``k0 + k1 z^-1``.

    ValueError for a negative or non-finite gain, both gains 0, or gains ``k0``, ``k1`` that are
    not finite (``Kd / Ts`` overflows for a Ts of about 1e-310 s) [N m/rad]."""
    Ts = check_sampling_period(Ts)
    for name, v in (("Kp", Kp), ("Kd", Kd)):
        if not math.isfinite(float(v)) or float(v) < 0.0:
            raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
    if Kp == 0.0 and Kd == 0.0:
        raise ValueError(MESSAGES["gains"])
    k0, k1 = float(Kp) + float(Kd) / Ts, -float(Kd) / Ts
    if not (math.isfinite(k0) and math.isfinite(k1)):  # a subnormal Ts: every torque would be refused
        raise ValueError(MESSAGES["pd_gain"] % (repr(float(Kd)), repr(Ts), repr(k0)))
    return k0, k1


def pd_zero(Kp: float, Kd: float, Ts: float) -> float:
    """Zero of the discrete PD, ``Kd / (Kp Ts + Kd)`` (a pole of ``Gclosed^-1``)."""
    k0, k1 = pd_filter(Kp, Kd, Ts)
    return -k1 / k0


def extrapolation_coefficients(order: int, ahead: int = 2) -> tuple[float, ...]:
    """Weights ``c`` with ``x[k + ahead] ~ sum_i c[i] x[k - i]`` (Lagrange extrapolation).

    ``order = -1`` means no extrapolation: the present sample stands for ``x[k + ahead]`` (weight
    1), so a filter that needs the preview acts on the reference delayed by ``ahead`` samples.
    """
    if int(order) != order or order < -1 or order > 6:
        raise ValueError(f"ff_extrapolation must be an integer from -1 to 6, got {order!r}")
    order = int(order)
    if order == -1:
        return (1.0,)
    nodes = [-i for i in range(order + 1)]
    coeffs = []
    for i, xi in enumerate(nodes):
        w = 1.0
        for j, xj in enumerate(nodes):
            if j != i:
                w *= (ahead - xj) / (xi - xj)
        coeffs.append(w)
    return tuple(coeffs)


def feedforward(model: DiscreteModel, Kp: float, Kd: float, extrapolation: int = 3, delay: int = 0, *,
                preview: bool = False) -> TF:
    """Hybrid feedforward block ``Ff = G* Gclosed^-1`` of one phase (see module docstring), for a
    loop with ``delay`` samples of transport delay.

    It needs the reference ``2 + delay`` samples ahead. ``preview=False``: the filter applied to
    the present reference, that preview extrapolated (order ``extrapolation``; -1: none, so the
    reference acts ``2 + delay`` samples late). ``preview=True``: the filter applied to the
    reference two samples ahead (the pattern's ``theta_ref_preview``), the last ``delay``
    samples extrapolated from it likewise.
    """
    num, den = _feedforward_core(model, Kp, Kd, delay)
    return polymul(_feedforward_extrapolation(extrapolation, delay, preview), num), den


def feedforward_pair(model: DiscreteModel, Kp: float, Kd: float, extrapolation: int = 3,
                     delay: int = 0) -> tuple[TF, TF]:
    """``(feedforward(..., preview=False), feedforward(..., preview=True))``, their common part
    computed once."""
    num, den = _feedforward_core(model, Kp, Kd, delay)
    return tuple((polymul(_feedforward_extrapolation(extrapolation, delay, preview), num), den)
                 for preview in (False, True))


def _feedforward_core(model: DiscreteModel, Kp: float, Kd: float, delay: int) -> TF:
    """``Ff`` without its preview: ``(b0 + b1 z^-1)(Ao + z^-(1+d) Bo Cfb) / ((b1 + b0)^2 Cfb)``."""
    k0, k1 = pd_filter(Kp, Kd, model.Ts)
    b1, b0 = model.b1, model.b0
    loop = polymul((0.0,) * (1 + delay) + (b1, b0), (k0, k1))  # z^-delay Bo Cfb (in z^-1)
    closed = [a + c for a, c in zip(model.Ao + (0.0,) * (len(loop) - 3), loop)]  # Ao + z^-delay Bo Cfb
    num = polymul((b0, b1), closed)
    # the square as a product, the correctly rounded one (pow(x, 2) is not always; a C compiler
    # turns it into this product, so the C controller's design is the same to the last bit)
    den = tuple((b1 + b0) * (b1 + b0) * c for c in (k0, k1))
    return num, den


def _feedforward_extrapolation(extrapolation: int, delay: int, preview: bool) -> tuple[float, ...]:
    if preview:
        return extrapolation_coefficients(extrapolation, delay) if delay else (1.0,)
    return extrapolation_coefficients(extrapolation, 2 + delay)
