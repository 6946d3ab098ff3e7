"""Exponential integrator of the knee plant: the phi-functions of ETDRK4 from the exponential
of an augmented block matrix (:func:`phi_functions`), the coefficient set of a step
(:func:`coefficients`) and the per-step kernels (:func:`step_rigid`, :func:`step_any`), in plain
Python floats (see ``plants/knee.py`` and ``plants/README.md``, "Integrator").

Cox-Matthews ETDRK4 for ``x' = L x + G v + w + e n(theta, t)`` with v and w constant over the
step::

    a = E2 x + qg v + qw + qe n(x, t)
    b = E2 x + qg v + qw + qe n(a, t + h/2)
    c = E2 a + qg v + qw + qe (2 n(b, t + h/2) - n(x, t))
    x+ = E x + pg v + pw + f1 n(x) + f2' (n(a) + n(b)) + f3 n(c)

with E = exp(hL), E2 = exp(hL/2), qg, qe, qw = (h/2) phi1(hL/2) G, e, w, pg, pw = h phi1(hL) G, w,
f1 = h (phi1 - 3 phi2 + 4 phi3) e, f2' = 2 h (phi2 - 2 phi3) e, f3 = h (4 phi3 - phi2) e. n is
needed at the load angle only, so of a full a only E2's angle row is used for c. n = gk
(sin(theta) - cos(theta_cell) theta) + d_h: the gravity linearised at the cell angle is in L, so
n varies little along the fast transients of the step.
"""

from __future__ import annotations

import math
import operator
from typing import Callable, Optional

import numpy as np

__all__ = ["phi_functions", "coefficients", "step_rigid", "step_any"]


def _balance(L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal similarity D^-1 L D with power-of-two factors (exact, Parlett-Reinsch) that
    equalises row and column norms; returns (D^-1 L D, diag(D)). Plain Python: n <= 5."""
    A = [[float(v) for v in row] for row in np.asarray(L, dtype=float)]
    n = len(A)
    d = [1.0] * n
    for _ in range(64):
        converged = True
        for i in range(n):
            c = sum(abs(A[j][i]) for j in range(n) if j != i)
            r = sum(abs(A[i][j]) for j in range(n) if j != i)
            if c == 0.0 or r == 0.0 or not (math.isfinite(c) and math.isfinite(r)):
                continue  # (with c or r infinite the loops below would never end)
            f, total = 1.0, c + r
            while c < 0.5 * r:
                c, r, f = 2.0 * c, 0.5 * r, 2.0 * f
            while c >= 2.0 * r:
                c, r, f = 0.5 * c, 2.0 * r, 0.5 * f
            if c + r < 0.95 * total:
                converged = False
                d[i] *= f
                for j in range(n):
                    A[j][i] *= f
                    A[i][j] /= f
        if converged:
            break
    return np.array(A), np.array(d)


def _expm_half_and_full(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """exp(A / 2) and exp(A) of a small, balanced matrix: Taylor series of degree 18 after
    scaling to norm <= 1/2 (truncation < 1e-22), then squaring (at least once, so that
    exp(A / 2) is the last-but-one square).

    Only matrix products are used. ``scipy.linalg.expm`` gives the same numbers (to 1.1e-14
    relative on this plant's balanced matrices, checked by a test) but goes through LAPACK
    calls that, on a loaded two-core machine, were measured at 3-20 ms per call instead of
    20-80 us (OpenBLAS worker threads waiting for a core); coefficient sets are rebuilt at run
    time (new J/B draws, new gravity linearisation cells), so that cost would reach the loop.
    """
    n = A.shape[0]
    norm = float(np.abs(A).sum(axis=1).max())
    if not math.isfinite(norm):
        raise ValueError(f"plant linear model is not finite (norm {norm!r}): check its parameters")
    squarings = max(1, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 1
    X = A / (2.0 ** squarings)
    eye = np.eye(n)
    E = eye.copy()
    for k in range(18, 0, -1):
        E = X @ E
        E /= k
        E += eye
    for _ in range(squarings - 1):
        E = E @ E
    return E, E @ E


def phi_functions(L: np.ndarray, h: float) -> tuple[np.ndarray, ...]:
    """phi-functions of ETDRK4 for x' = L x + ... over a step h.

    Parameters
    ----------
    L : numpy.ndarray
        Linear part (n x n), 1/s.
    h : float
        Step length (s).

    Returns
    -------
    tuple of numpy.ndarray
        ``exp(hL), phi1(hL), phi2(hL), phi3(hL), exp(hL/2), phi1(hL/2)`` with
        phi_k(z) = sum_j z^j / (j + k)!.

    Notes
    -----
    From the exponential of the augmented block matrix M = [[hL, I, 0, 0], [0, 0, I, 0],
    [0, 0, 0, I], [0, 0, 0, 0]], whose first block row is [exp(hL), phi1, phi2, phi3] (no
    inverse of L, which is singular); the first block row of exp(M / 2) is
    [exp(hL/2), phi1(hL/2) / 2, ...], available as the last-but-one square. L is balanced
    first by an exact power-of-two diagonal similarity (angles and velocities differ by orders
    of magnitude).
    """
    Lb, d = _balance(L)
    n = Lb.shape[0]
    eye = np.eye(n)
    M = np.zeros((4 * n, 4 * n))
    M[:n, :n] = h * Lb
    M[:n, n:2 * n] = eye
    M[n:2 * n, 2 * n:3 * n] = eye
    M[2 * n:3 * n, 3 * n:] = eye
    Xh, X = _expm_half_and_full(M)
    blocks = (X[:n, :n], X[:n, n:2 * n], X[:n, 2 * n:3 * n], X[:n, 3 * n:],
              Xh[:n, :n], 2.0 * Xh[:n, n:2 * n])
    scale = d[:, None] / d[None, :]          # D X D^-1
    return tuple(b * scale for b in blocks)


def coefficients(L: np.ndarray, G: np.ndarray, e: np.ndarray, w: np.ndarray, h: float,
                 gc: float) -> tuple:
    """The coefficient set of one step of length h (see the module docstring):
    ``(E, E2, qg, qe, pg, f1, f2', f3, gc, qw, pw)`` as tuples of floats."""
    E, P1, P2, P3, E2, P1h = phi_functions(L, h)
    hq = 0.5 * h * P1h
    f1 = h * ((P1 - 3.0 * P2 + 4.0 * P3) @ e)
    f2 = 2.0 * h * ((P2 - 2.0 * P3) @ e)        # factor 2 of (N_a + N_b) folded in
    f3 = h * ((4.0 * P3 - P2) @ e)
    return (tuple(map(tuple, E.tolist())), tuple(map(tuple, E2.tolist())),
            tuple((hq @ G).tolist()), tuple((hq @ e).tolist()), tuple((h * (P1 @ G)).tolist()),
            tuple(f1.tolist()), tuple(f2.tolist()), tuple(f3.tolist()), gc,
            tuple((hq @ w).tolist()), tuple((h * (P1 @ w)).tolist()))


def step_rigid(x: list[float], v: float, t: float, h: float, coef: tuple, gk: float,
               hum: Optional[Callable[[float], float]]) -> list[float]:
    """One ETDRK4 step for the rigid plant without actuator (x = theta, omega; w = 0), unrolled.
    ``hum(t)`` is the human disturbance (None: zero)."""
    (E, E2, qg, qe, pg, f1, f2, f3, gc, _, _) = coef
    x0, x1 = x
    sin = math.sin
    if hum is not None:
        dx, dm, de = hum(t), hum(t + 0.5 * h), hum(t + h)
    else:
        dx = dm = de = 0.0
    e2r0, e2r1 = E2
    q0, q1 = qe
    nx = gk * sin(x0) - gc * x0 + dx
    b0 = e2r0[0] * x0 + e2r0[1] * x1 + qg[0] * v
    b1 = e2r1[0] * x0 + e2r1[1] * x1 + qg[1] * v
    a0 = b0 + q0 * nx
    a1 = b1 + q1 * nx
    na = gk * sin(a0) - gc * a0 + dm
    bt = b0 + q0 * na
    nb = gk * sin(bt) - gc * bt + dm
    ct = e2r0[0] * a0 + e2r0[1] * a1 + qg[0] * v + q0 * (2.0 * nb - nx)
    nc = gk * sin(ct) - gc * ct + de
    s = na + nb
    er0, er1 = E
    return [er0[0] * x0 + er0[1] * x1 + pg[0] * v + f1[0] * nx + f2[0] * s + f3[0] * nc,
            er1[0] * x0 + er1[1] * x1 + pg[1] * v + f1[1] * nx + f2[1] * s + f3[1] * nc]


def step_any(x: list[float], v: float, t: float, h: float, coef: tuple, gk: float,
             hum: Optional[Callable[[float], float]], ith: int, affine: bool = False) -> list[float]:
    """One ETDRK4 step for any state layout (load angle at ``ith``); ``affine`` adds the
    constant term w of a backlash or friction mode."""
    (E, E2, qg, qe, pg, f1, f2, f3, gc, qw, pw) = coef
    sin = math.sin
    if hum is not None:
        dx, dm, de = hum(t), hum(t + 0.5 * h), hum(t + h)
    else:
        dx = dm = de = 0.0
    mul = operator.mul
    xt = x[ith]
    nx = gk * sin(xt) - gc * xt + dx
    if affine:
        base = [sum(map(mul, r, x)) + g * v + c for r, g, c in zip(E2, qg, qw)]
    else:
        base = [sum(map(mul, r, x)) + g * v for r, g in zip(E2, qg)]
    a = [b + q * nx for b, q in zip(base, qe)]
    at = a[ith]
    na = gk * sin(at) - gc * at + dm
    bt = base[ith] + qe[ith] * na
    nb = gk * sin(bt) - gc * bt + dm
    ct = sum(map(mul, E2[ith], a)) + qg[ith] * v + qe[ith] * (2.0 * nb - nx)
    if affine:
        ct += qw[ith]
    nc = gk * sin(ct) - gc * ct + de
    s = na + nb
    if affine:
        return [sum(map(mul, row, x)) + p * v + c0 + c1 * nx + c2 * s + c3 * nc
                for row, p, c0, c1, c2, c3 in zip(E, pg, pw, f1, f2, f3)]
    return [sum(map(mul, row, x)) + p * v + c1 * nx + c2 * s + c3 * nc
            for row, p, c1, c2, c3 in zip(E, pg, f1, f2, f3)]
