"""The heat transport's linear solver: Jacobi-preconditioned BiCGSTAB.

Used by the field (:mod:`aquifer.embedded`) and by the source attribution's
windowed solves (:mod:`aquifer.attribution`), which is why it is a module of
its own below both.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from grid.errors import AquiferError

__all__ = ["bicgstab_jacobi", "dot"]


def dot(a: np.ndarray, b: np.ndarray) -> float:
    # numpy's pairwise sum, not BLAS ddot: a multi-threaded BLAS competing
    # with other processes for 2 cores made each 40k-element dot ~8 ms.
    return float(np.multiply(a, b).sum())


def bicgstab_jacobi(
    mat: sp.csr_matrix, inv_diag: np.ndarray, rhs: np.ndarray, x0: np.ndarray, rtol: float, maxiter: int = 500
) -> tuple[np.ndarray, int]:
    """Jacobi-preconditioned BiCGSTAB (van der Vorst 1992) from ``x0``.

    The transport matrix is an M-matrix dominated by its storage diagonal
    except next to pumping wells, so the diagonal preconditioner converges
    in 5-20 iterations; stops at ||r|| <= rtol ||rhs||. Returns (x, iterations).
    """
    x = x0.copy()
    r = rhs - mat @ x
    target = rtol * math.sqrt(dot(rhs, rhs))
    if math.sqrt(dot(r, r)) <= target:
        return x, 0
    r_hat = r.copy()
    rho = alpha = omega = 1.0
    v = np.zeros_like(x)
    p = np.zeros_like(x)
    for it in range(1, maxiter + 1):
        rho_new = dot(r_hat, r)
        if rho_new == 0.0:
            break
        beta = (rho_new / rho) * (alpha / omega)
        rho = rho_new
        p = r + beta * (p - omega * v)
        p_hat = inv_diag * p
        v = mat @ p_hat
        alpha = rho / dot(r_hat, v)
        s = r - alpha * v
        if math.sqrt(dot(s, s)) <= target:
            x += alpha * p_hat
            return x, it
        s_hat = inv_diag * s
        t = mat @ s_hat
        tt = dot(t, t)
        omega = dot(t, s) / tt if tt > 0 else 0.0
        x += alpha * p_hat + omega * s_hat
        r = s - omega * t
        if math.sqrt(dot(r, r)) <= target:
            return x, it
        if omega == 0.0:
            break
    raise AquiferError(f"heat transport solve did not reach rtol {rtol:g} in {it} BiCGSTAB iterations")
