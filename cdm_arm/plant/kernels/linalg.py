"""Dense LU with partial pivoting for the Rosenbrock stages (small 4n × 4n systems, in place,
no allocation): LAPACK dgetf2's algorithm, so that the fused engine matches the NumPy plant to
round-off."""

from __future__ import annotations

import numba as nb


@nb.njit(cache=True)
def _lu_factor(A, piv, m):
    """In-place LU with partial pivoting (LAPACK dgetf2's algorithm)."""
    for k in range(m):
        p = k
        amax = abs(A[k, k])
        for i in range(k + 1, m):
            v = abs(A[i, k])
            if v > amax:
                amax = v
                p = i
        piv[k] = p
        if p != k:
            for j in range(m):
                tmp = A[k, j]
                A[k, j] = A[p, j]
                A[p, j] = tmp
        if A[k, k] != 0.0:
            inv = 1.0 / A[k, k]
            for i in range(k + 1, m):
                A[i, k] *= inv
        for i in range(k + 1, m):
            lik = A[i, k]
            if lik != 0.0:
                for j in range(k + 1, m):
                    A[i, j] -= lik * A[k, j]


@nb.njit(cache=True)
def _lu_solve(A, piv, b, m):
    """Solve in place with the factors of :func:`_lu_factor`."""
    for k in range(m):
        p = piv[k]
        if p != k:
            tmp = b[k]
            b[k] = b[p]
            b[p] = tmp
    for i in range(m):
        s = b[i]
        for j in range(i):
            s -= A[i, j] * b[j]
        b[i] = s
    for i in range(m - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, m):
            s -= A[i, j] * b[j]
        b[i] = s / A[i, i]

