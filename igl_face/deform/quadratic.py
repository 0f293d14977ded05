"""Prepared solvers for quadratic energies under handle constraints.

``ConstrainedQuadratic`` minimises

    E(x) = 1/2 tr(x^T Q x) - tr(x^T B) [+ sum_i w_i |C_i x - T_i|^2 for soft handles]

subject to ``C x = T`` for hard handles, where ``C (k,n)`` is ``Handles.constraint_matrix``
(vertex handles and surface-point handles). It is the linear algebra shared by the linear
deformers (biharmonic, Laplacian editing) and the global step of ARAP: the constructor does the
work that depends only on ``Q`` and the handles (elimination, one sparse Cholesky factorisation);
``solve`` is a few sparse products and one back-substitution for all columns at once.

Hard constraints are eliminated, not added with multipliers, so the reduced system stays sparse
symmetric positive definite (CHOLMOD, through cholespy). A vertex handle fixes its vertex. A
surface-point handle ``sum_j b_j x_{v_j} = t`` makes one of its vertices dependent, the free one
with the largest barycentric weight: ``x = N y + M T`` with ``y`` the remaining unknowns, and the
reduced system is ``N^T Q N y = N^T (B - Q M T)``.

For linear methods the solution is linear in the targets, so when the handles come in groups
(``Handles.groups``) whose targets are affine images of their rest points (a rigid drag, as in the
libigl tutorials), the solution is a sum of responses precomputed at prepare time: one dense
``(n, 4g) @ (4g, 3)`` product instead of a back-substitution.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from igl_face.deform.handles import Handles
from igl_face.errors import DeformError, HandleError
from igl_face.threads import single_blas_thread

__all__ = ["CholeskyFactor", "ConstrainedQuadratic", "unconstrained_components"]


class CholeskyFactor:
    """A sparse Cholesky factorisation of an SPD matrix ``A (n,n)``, reused for many solves.

    CHOLMOD through cholespy (only the lower triangle of ``A`` is read); scipy's ``splu`` where
    cholespy is unavailable. A matrix that is not positive definite raises ``DeformError``.
    """

    def __init__(self, A: sp.spmatrix, what: str = "system matrix") -> None:
        A = sp.csc_matrix(A, dtype=np.float64)
        if A.shape[0] != A.shape[1]:
            raise DeformError(f"{what} must be square, got {A.shape}")
        self.n = int(A.shape[0])
        self._chol: Any = None
        self._lu: Any = None
        try:
            import cholespy
        except ImportError:  # pragma: no cover - cholespy is a dependency
            cholespy = None
        if cholespy is not None:
            lower = sp.tril(A, format="csc")
            lower.sort_indices()
            try:
                self._chol = cholespy.CholeskySolverD(
                    self.n,
                    lower.indptr.astype(np.int32),
                    lower.indices.astype(np.int32),
                    np.ascontiguousarray(lower.data),
                    cholespy.MatrixType.CSC,
                )
            except ValueError as exc:
                raise DeformError(
                    f"{what} is not positive definite ({exc}); is every part of the mesh constrained?"
                ) from None
        else:  # pragma: no cover
            try:
                self._lu = spla.splu(A)
            except RuntimeError as exc:
                raise DeformError(f"{what} is singular ({exc})") from None

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``A^{-1} b`` for ``b (n,) or (n,m) float64``; a new array of the same shape."""
        b = np.ascontiguousarray(b, dtype=np.float64)
        if self._chol is not None:
            x = np.empty_like(b)
            if b.size:
                self._chol.solve(b, x)
            return x
        return self._lu.solve(b)  # pragma: no cover


def unconstrained_components(Q: sp.spmatrix, constrained: np.ndarray) -> np.ndarray:
    """Connected components of the graph of ``Q (n,n)`` that hold no constrained unknown.

    ``constrained : (n,) bool``. Returns ``(c,) int64``, one representative unknown per such
    component (empty when every component is constrained). An operator that annihilates constants
    (a Laplacian) is singular on those components.
    """
    n_comp, labels = csgraph.connected_components(sp.csr_matrix(Q), directed=False)
    has = np.zeros(n_comp, bool)
    has[labels[np.asarray(constrained, bool)]] = True
    bad = np.flatnonzero(~has)
    first = np.full(n_comp, -1, np.int64)
    first[labels[::-1]] = np.arange(len(labels))[::-1]
    return first[bad]


class _Core:
    """The elimination for ``N`` scalar unknowns per column: ``Q (N,N)``, ``C (K,N)``, ``T (K,m)``."""

    def __init__(self, Q: sp.csr_matrix, C: sp.csr_matrix, weights: np.ndarray | None) -> None:
        N = Q.shape[0]
        K = C.shape[0]
        self.N, self.K = N, K
        self.soft = weights is not None
        if self.soft:
            CtW = sp.csr_matrix(C.T.multiply(2.0 * np.asarray(weights)[None, :]))
            self.CtW = CtW
            self.factor = CholeskyFactor(sp.csr_matrix(Q + CtW @ C), "system matrix with soft handles")
            return

        rk, kcol, kval, rs, dcol, free_cols, Cs = _classify_unknowns(C, N)
        self.kcol, self.dcol, self.fcol = kcol, dcol, free_cols
        self.rk, self.rs = rk, rs
        self.S, self.G_T, self.G_F = _eliminate(Cs, rk, kcol, kval, rs, dcol, free_cols, K)
        self.N_mat, self.M_mat = _reduction(N, K, free_cols, dcol, kcol, self.S, self.G_T, self.G_F)
        self.NT = sp.csr_matrix(self.N_mat.T)
        self.R = sp.csr_matrix(self.NT @ (Q @ self.M_mat))  # (nf, K)
        self.simple = len(rs) == 0
        self.factor = (
            CholeskyFactor(sp.csr_matrix(self.NT @ Q @ self.N_mat), "reduced system matrix")
            if len(free_cols) else None
        )

    def solve(self, T: np.ndarray, B: np.ndarray | None) -> np.ndarray:
        """``x (N,m)`` for ``T (K,m)`` and ``B (N,m)`` or ``None`` (zero)."""
        m = T.shape[1]
        if self.soft:
            rhs = self.CtW @ T
            if B is not None:
                rhs += B
            return self.factor.solve(rhs)
        x = np.empty((self.N, m))
        y = np.zeros((0, m))
        if self.factor is not None:
            rhs = np.ascontiguousarray(self.R @ T)
            if B is not None and self.simple:
                _gather_minus(np.ascontiguousarray(B, dtype=np.float64), self.fcol, rhs)
            else:
                rhs = -rhs
                if B is not None:
                    rhs += self.NT @ B
            y = self.factor.solve(rhs)
            _scatter_rows(y, self.fcol, x)
        if len(self.kcol):
            x[self.kcol] = self.S @ T
        if len(self.dcol):
            x[self.dcol] = self.G_T @ T - self.G_F @ y
        return x


@numba.njit(cache=True, nogil=True)
def _gather_minus(B: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover
    """``out[i] = B[rows[i]] - out[i]``: the reduced right-hand side (fancy indexing is slower)."""
    for i in range(rows.shape[0]):
        r = rows[i]
        for c in range(out.shape[1]):
            out[i, c] = B[r, c] - out[i, c]


@numba.njit(cache=True, nogil=True)
def _scatter_rows(y: np.ndarray, rows: np.ndarray, x: np.ndarray) -> None:  # pragma: no cover
    """``x[rows[i]] = y[i]``."""
    for i in range(rows.shape[0]):
        r = rows[i]
        for c in range(x.shape[1]):
            x[r, c] = y[i, c]


def _classify_unknowns(C: sp.spmatrix, N: int) -> tuple[np.ndarray, ...]:
    """Which unknowns the constraint rows ``C (K,N)`` fix, make dependent, or leave free.

    A row with one nonzero fixes its unknown (``rk`` rows, ``kcol`` unknowns, ``kval`` weights);
    every other row (a surface point) makes one free unknown dependent (``rs`` rows, ``dcol``), the
    one of largest weight among those not yet taken, rows with fewest candidates first; ``fcol``
    stay free. Returns ``(rk, kcol, kval, rs, dcol, fcol, C[rs])``.
    """
    C = sp.csr_matrix(C)
    C.sum_duplicates()
    C.eliminate_zeros()
    nnz_row = np.diff(C.indptr)
    if (nnz_row == 0).any():
        raise HandleError(f"handle {int(np.flatnonzero(nnz_row == 0)[0])} has all-zero weights")
    rk = np.flatnonzero(nnz_row == 1)
    kcol = C.indices[C.indptr[rk]]
    kval = C.data[C.indptr[rk]]
    uniq, cnt = np.unique(kcol, return_counts=True)
    if (cnt > 1).any():
        raise HandleError(f"conflicting handles: vertex {int(uniq[cnt > 1][0])} is constrained twice")
    known = np.zeros(N, bool)
    known[kcol] = True
    rs = np.flatnonzero(nnz_row > 1)
    taken = known.copy()
    dcol = np.empty(len(rs), np.int64)
    Cs = C[rs]
    n_cand = np.array(
        [int((~known[Cs.indices[Cs.indptr[i]:Cs.indptr[i + 1]]]).sum()) for i in range(len(rs))],
        dtype=np.int64,
    )
    for i in np.argsort(n_cand, kind="stable"):
        cols = Cs.indices[Cs.indptr[i]:Cs.indptr[i + 1]]
        vals = np.abs(Cs.data[Cs.indptr[i]:Cs.indptr[i + 1]])
        free = ~taken[cols]
        if not free.any():
            raise HandleError(
                f"over-determined handles: surface handle {int(rs[i])} has no free vertex "
                f"(vertices {cols.tolist()} are all fixed by other handles)"
            )
        j = cols[free][np.argmax(vals[free])]
        dcol[i] = j
        taken[j] = True
    return rk, kcol, kval, rs, dcol, np.flatnonzero(~taken), Cs


def _eliminate(Cs: sp.spmatrix, rk: np.ndarray, kcol: np.ndarray, kval: np.ndarray, rs: np.ndarray,
               dcol: np.ndarray, fcol: np.ndarray, K: int) -> tuple[sp.csr_matrix, ...]:
    """``S, G_T, G_F`` with ``x_K = S T`` and ``x_D = G_T T - G_F x_F`` for targets ``T (K,m)``."""
    S = sp.csr_matrix((1.0 / kval, (np.arange(len(rk)), rk)), shape=(len(rk), K))
    Cs = sp.csc_matrix(Cs)
    C_DD = Cs[:, dcol].tocsc()
    C_SK = Cs[:, kcol]
    C_SF = Cs[:, fcol]
    E_S = sp.csr_matrix((np.ones(len(rs)), (np.arange(len(rs)), rs)), shape=(len(rs), K))
    rhs_T = sp.csr_matrix(E_S - C_SK @ S)
    if len(rs) == 0:
        return S, sp.csr_matrix((0, K)), sp.csr_matrix((0, len(fcol)))
    if C_DD.nnz == len(rs) and (C_DD.indices == np.arange(len(rs))).all():
        inv = sp.diags(1.0 / C_DD.diagonal())
        return S, sp.csr_matrix(inv @ rhs_T), sp.csr_matrix(inv @ C_SF)
    try:
        lu = spla.splu(C_DD)
    except RuntimeError:
        raise HandleError(
            "surface handles are not independent (they over-constrain the same vertices)"
        ) from None
    G_T = sp.csr_matrix(lu.solve(rhs_T.toarray()))
    G_F = sp.csr_matrix(lu.solve(C_SF.toarray()))
    G_T.eliminate_zeros()
    G_F.eliminate_zeros()
    return S, G_T, G_F


def _reduction(N: int, K: int, fcol: np.ndarray, dcol: np.ndarray, kcol: np.ndarray, S: sp.csr_matrix,
               G_T: sp.csr_matrix, G_F: sp.csr_matrix) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """``x = N_mat x_F + M_mat T``: the unknowns from the free ones and the targets."""
    nf = len(fcol)
    Nmat = sp.vstack([sp.eye(nf, format="csr"), -G_F]).tocsr()
    order = np.concatenate([fcol, dcol])
    perm = sp.csr_matrix((np.ones(len(order)), (order, np.arange(len(order)))), shape=(N, nf + len(dcol)))
    N_mat = sp.csr_matrix(perm @ Nmat)  # (N, nf)
    M = sp.vstack([sp.csr_matrix((nf, K)), G_T, S]).tocsr()
    order = np.concatenate([fcol, dcol, kcol])
    perm = sp.csr_matrix((np.ones(N), (order, np.arange(N))), shape=(N, N))
    return N_mat, sp.csr_matrix(perm @ M)  # (N, K)


class ConstrainedQuadratic:
    """Minimise ``1/2 tr(x^T Q x) - tr(x^T B)`` over ``x (n,3)`` with handle constraints.

    Parameters
    ----------
    Q : (n,n) sparse, symmetric, positive definite on the unknowns the hard handles leave free,
        applied to each of the 3 columns of ``x``; or (3n,3n) coupling the coordinates, acting on
        ``x.ravel()`` (vertex-major: ``x0, y0, z0, x1, ...``).
    handles : hard (``weights is None``: ``C x = T`` exactly) or soft (the energy gains
        ``sum_i w_i |C_i x - T_i|^2``), with ``C = handles.constraint_matrix(n) (k,n)``.
    n : number of vertices.
    B : (n,3) float64 or None (zero), the default linear term of ``solve``.
    reference : (k,3) float64 or None. With it, and at most ``max_groups`` handle groups, the
        responses to affine motions of each group's reference points are precomputed, and
        ``solve`` with targets that move every group affinely (rigid drags of the rest points)
        and the default ``B`` is one dense ``(n,4g) @ (4g,3)`` product. Sound only for linear
        methods, where ``Q`` and ``B`` stay fixed.

    Raises ``HandleError`` for conflicting or over-determined handles and ``DeformError`` when the
    reduced system is not positive definite.
    """

    def __init__(
        self,
        Q: sp.spmatrix,
        handles: Handles,
        n: int,
        B: np.ndarray | None = None,
        reference: np.ndarray | None = None,
        max_groups: int = 16,
    ) -> None:
        Q = sp.csr_matrix(Q, dtype=np.float64)
        if Q.shape == (n, n):
            self.coupled = False
        elif Q.shape == (3 * n, 3 * n):
            self.coupled = True
        else:
            raise DeformError(f"Q must be ({n},{n}) or ({3 * n},{3 * n}), got {Q.shape}")
        self.n = n
        self.k = handles.k
        C = handles.constraint_matrix(n)
        w = handles.weights
        if self.coupled:
            C = sp.kron(C, sp.eye(3), format="csr")
            w = None if w is None else np.repeat(w, 3)
        self._core = _Core(Q, C, w)
        self.B = None if B is None else _check_B(B, n)
        self._groups: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._resp: np.ndarray | None = None
        self._x0: np.ndarray | None = None
        self.last_path = ""
        labels = np.unique(handles.groups)
        if reference is not None and 0 < len(labels) <= max_groups:
            P = np.asarray(reference, dtype=np.float64)
            if P.shape != (self.k, 3):
                raise HandleError(f"reference points must have shape ({self.k}, 3), got {P.shape}")
            self._prepare_groups(P, [np.flatnonzero(handles.groups == g) for g in labels])

    def _prepare_groups(self, P: np.ndarray, group_rows: list[np.ndarray]) -> None:
        g = len(group_rows)
        T = np.zeros((3 * self.k, 12 * g)) if self.coupled else np.zeros((self.k, 4 * g))
        for gi, rows in enumerate(group_rows):
            H = np.hstack([P[rows] - P[rows].mean(axis=0), np.ones((len(rows), 1))])
            if self.coupled:
                for a in range(4):
                    for c in range(3):
                        T[3 * rows + c, 12 * gi + 3 * a + c] = H[:, a]
            else:
                T[rows, 4 * gi:4 * gi + 4] = H
            self._groups.append((rows, H, np.linalg.pinv(H)))
        self._resp = np.ascontiguousarray(self._core.solve(T, None))
        if self.B is not None:
            m = 1 if self.coupled else 3
            self._x0 = self._core.solve(np.zeros((T.shape[0], m)), self._flat(self.B)).reshape(self.n, 3)
        self._scale = float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))

    def _flat(self, B: np.ndarray) -> np.ndarray:
        return B.reshape(-1, 1) if self.coupled else B

    def _affine_params(self, T: np.ndarray) -> np.ndarray | None:
        """``(4g,3)`` stacked ``[A_g^T; t_g^T]`` if every group's targets are affine, else None."""
        zs = []
        tol = 1e-12 * max(self._scale, float(np.abs(T).max()), 1e-300)
        for rows, H, Hp in self._groups:
            Tg = T[rows]
            Z = Hp @ Tg
            if np.abs(H @ Z - Tg).max() > tol:
                return None
            zs.append(Z)
        return np.vstack(zs)

    def moves_groups_affinely(self, T: np.ndarray) -> bool:
        """Whether ``solve(T)`` (with the prepared ``B``) takes the precomputed rigid-group path."""
        T = np.asarray(T, dtype=np.float64)
        if self._resp is None or T.shape != (self.k, 3):
            return False
        return self._affine_params(T) is not None

    @property
    def has_fast_path(self) -> bool:
        """Whether the rigid-group responses were precomputed."""
        return self._resp is not None

    def solve_columns(self, T: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``x (n,m) float64``: the solutions for ``m`` columns of targets ``T (k,m)`` and linear
        terms ``B (n,m)`` at once (one back-substitution; ``Q (n,n)`` only, not coupled)."""
        if self.coupled:
            raise DeformError("solve_columns needs an (n,n) Q, not a coupled (3n,3n) one")
        T = np.asarray(T, dtype=np.float64)
        B = np.asarray(B, dtype=np.float64)
        if T.ndim != 2 or T.shape[0] != self.k or B.shape != (self.n, T.shape[1]):
            raise DeformError(f"solve_columns: T must be ({self.k}, m) and B ({self.n}, m), "
                              f"got {T.shape} and {B.shape}")
        return self._core.solve(T, B)

    def solve(self, T: np.ndarray, B: np.ndarray | None = None) -> np.ndarray:
        """``x (n,3) float64`` for targets ``T (k,3)`` and linear term ``B (n,3)`` (None: prepared)."""
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (self.k, 3):
            raise HandleError(f"targets must have shape ({self.k}, 3), got {T.shape}")
        if B is None and self._resp is not None:
            with single_blas_thread():
                Z = self._affine_params(T)
                if Z is not None:
                    self.last_path = "groups"
                    x = (self._resp @ Z.ravel()).reshape(self.n, 3) if self.coupled else self._resp @ Z
                    if self._x0 is not None:
                        x += self._x0
                    return x
        self.last_path = "factor"
        Bx = self.B if B is None else _check_B(B, self.n)
        if self.coupled:
            x = self._core.solve(T.reshape(-1, 1), None if Bx is None else Bx.reshape(-1, 1))
            return x.reshape(self.n, 3)
        return self._core.solve(T, Bx)


def _check_B(B: np.ndarray, n: int) -> np.ndarray:
    B = np.asarray(B, dtype=np.float64)
    if B.shape != (n, 3):
        raise DeformError(f"B must have shape ({n}, 3), got {B.shape}")
    return B


def check_constrained(Q: sp.spmatrix, handles: Handles, n: int) -> None:
    """Raise ``DeformError`` if a connected part of the mesh holds no handle (its shape is free)."""
    constrained = np.zeros(n, bool)
    constrained[handles.vertex_ids[handles.bary > 0]] = True
    free = unconstrained_components(Q, constrained)
    if free.size:
        raise DeformError(
            f"{free.size} connected part(s) of the mesh have no handle (for example the part with "
            f"vertex {int(free[0])}); add a handle to each part"
        )
