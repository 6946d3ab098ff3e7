"""Exponential-integrator helpers of the knee plant: the phi-functions of ETDRK4 from the
exponential of an augmented block matrix (see :func:`phi_functions` and ``plants/knee.py``)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["phi_functions"]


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
            if c == 0.0 or r == 0.0:
                continue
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
