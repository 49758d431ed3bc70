"""Linear constraints on the basis H (Section 4.3).

`HConstraints` holds everything the H-update must respect:
- bounds `lower <= H <= upper` (default H >= 0, the non-negativity of ACLS, Section 4.2.1);
- energy conservation of each basis BRDF (Section 4.3.1, Eq. 6): sum_i H_ji dw_i <= 1,
  with dw the solid-angle weight of each column; dw may also be (p, m), p energy rows
  per basis (e.g. one per colour channel, zero on the other channels' columns).
  Reciprocity is a property of the
  parameterization (phi_d + pi -> phi_d), not a constraint here;
- general rows `l <= A h <= u` on h = H.ravel() (row-major, index j * m + i). The BRDF
  level builds its value and monotonicity constraints this way (Section 4.3.2).
- `cone`: the same value/monotone set written as h = T y, y >= 0 (brdf_constraints sets it);
  with `cone_steps` the H-update is solved in that form (steps.cone_h_step), exactly feasible.
"""

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from ..errors import ISTError
from ..hints import ArrayLike
from .qp import solve_qp


@dataclass
class HConstraints:
    """Constraints on H (k x m). See the module docstring."""

    lower: object = 0.0
    upper: object = np.inf
    dw: Optional[np.ndarray] = None
    A: Optional[np.ndarray] = None
    l: Optional[np.ndarray] = None
    u: Optional[np.ndarray] = None
    cone: Optional[tuple] = None    # per term 'free', 'constant' or 'monotone': see cone_h_step
    cone_steps: bool = False        # H-steps in that cone form (steps.cone_h_step)

    def checked(self, k, m):
        """A copy with arrays of the right shapes; ISTError on a mismatch."""
        lower = np.broadcast_to(np.asarray(self.lower, dtype=np.float64), (k, m)) if np.ndim(self.lower) else float(self.lower)
        upper = np.broadcast_to(np.asarray(self.upper, dtype=np.float64), (k, m)) if np.ndim(self.upper) else float(self.upper)
        if np.any(np.asarray(lower) < 0):
            raise ISTError("HConstraints.lower must be >= 0: H is non-negative (Section 4.2.1)")
        if np.any(np.asarray(upper) < np.asarray(lower)):
            raise ISTError("HConstraints: upper < lower for some entry of H")
        dw = None
        if self.dw is not None:
            dw = np.atleast_2d(np.asarray(self.dw, dtype=np.float64))
            if dw.ndim != 2 or dw.shape[1] != m:
                raise ISTError(f"HConstraints.dw has shape {np.shape(self.dw)}; V has {m} columns, "
                               "so dw must be (m,) or (p, m)")
            if np.any(dw < 0) or not np.all(np.isfinite(dw)):
                raise ISTError("HConstraints.dw: solid angles must be finite and >= 0")
        A = l = u = None
        if self.A is not None:
            A = np.atleast_2d(np.asarray(self.A, dtype=np.float64))
            if A.shape[1] != k * m:
                raise ISTError(f"HConstraints.A has {A.shape[1]} columns; H.ravel() has k*m = {k * m}")
            p = A.shape[0]
            l = np.broadcast_to(np.asarray(-np.inf if self.l is None else self.l, dtype=np.float64), (p,))
            u = np.broadcast_to(np.asarray(np.inf if self.u is None else self.u, dtype=np.float64), (p,))
            if np.any(l > u):
                raise ISTError("HConstraints: l > u for some general constraint")
        cone = None if self.cone is None else tuple(self.cone)
        if cone is not None and len(cone) != k:
            raise ISTError(f"HConstraints.cone names {len(cone)} terms; H has k = {k}")
        return HConstraints(lower, upper, dw, A, l, u, cone, bool(self.cone_steps) and cone is not None)

    @property
    def plain_bounds(self):
        """True when only H >= 0 applies (the batched column solver is exact)."""
        return np.ndim(self.lower) == 0 and self.lower == 0 and np.ndim(self.upper) == 0 and np.isinf(self.upper)

    @property
    def dense(self):
        """True when the H-update needs the dense QP (general rows or general bounds)."""
        return self.A is not None or not self.plain_bounds

    def energy(self, H):
        """Energy of each basis row, sum_i H_ji dw_i (Section 4.3.1, Eq. 6): the largest over energy rows."""
        if self.dw is None:
            return np.zeros(H.shape[0])
        return (H @ np.atleast_2d(self.dw).T).max(1)

    def general_rows(self, k, m):
        """(A, l, u) of the general rows plus the energy rows, or (None, None, None)."""
        As, ls, us = [], [], []
        if self.A is not None:
            As.append(self.A)
            ls.append(self.l)
            us.append(self.u)
        if self.dw is not None:
            dw = np.atleast_2d(self.dw)
            p = dw.shape[0]
            E = np.zeros((k * p, k * m))
            for j in range(k):
                E[j * p:(j + 1) * p, j * m:(j + 1) * m] = dw
            As.append(E)
            ls.append(np.full(k * p, -np.inf))
            us.append(np.ones(k * p))
        if not As:
            return None, None, None
        return np.concatenate(As), np.concatenate(ls), np.concatenate(us)

    def violation(self, H):
        """Largest violation of any constraint by H (0 when feasible)."""
        H = np.asarray(H, dtype=np.float64)
        k, m = H.shape
        v = [np.maximum(np.asarray(self.lower) - H, 0).max(), np.maximum(H - np.asarray(self.upper), 0).max()]
        if self.dw is not None:
            v.append(max(0.0, float((self.energy(H) - 1.0).max())))
        if self.A is not None:
            Ah = np.asarray(self.A) @ H.ravel()
            v.append(float(np.maximum(np.asarray(self.l) - Ah, 0).max(initial=0)))
            v.append(float(np.maximum(Ah - np.asarray(self.u), 0).max(initial=0)))
        return float(max(v))

    def project(self, H0):
        """A feasible H near H0: clip and scale for energy, else the nearest feasible point."""
        H0 = np.asarray(H0, dtype=np.float64)
        k, m = H0.shape
        H = np.clip(H0, self.lower, self.upper)
        if not self.dense:
            if self.dw is not None:
                e = self.energy(H)
                H = H / np.maximum(e, 1.0)[:, None]
            return H
        A, l, u = self.general_rows(k, m)
        try:
            x = solve_qp(np.eye(k * m), H.ravel(), A, l, u,
                         np.broadcast_to(self.lower, (k, m)).ravel(), np.broadcast_to(self.upper, (k, m)).ravel())
        except ISTError:
            if not self._cone_only():
                raise
            return self.cone_project(H0)
        return np.clip(x.reshape(k, m), self.lower, self.upper)

    def _cone_only(self):
        """Whether the set is the cone alone: cone terms, H >= 0 and no other bound."""
        return (self.cone is not None and self.dw is None and np.ndim(self.lower) == 0
                and float(self.lower) == 0.0 and np.ndim(self.upper) == 0 and np.isinf(self.upper))

    def cone_project(self, H):
        """The nearest point of the cone set, term by term and exact: a constant term its
        clipped mean, a monotone one its non-increasing isotonic regression (scipy's
        pool-adjacent-violators) clipped at 0, a free one clipped at 0. solve_qp's dense
        least-distance problem can call a feasible set infeasible when H0 spans many
        orders of magnitude (a 2D fit's H at 2e11 beside entries of 2, from a theta_h
        row with almost no data)."""
        from scipy.optimize import isotonic_regression
        out = np.maximum(np.asarray(H, dtype=np.float64), 0.0)
        for t, kind in enumerate(self.cone):
            if kind == "constant":
                out[t] = max(float(np.mean(H[t])), 0.0)
            elif kind == "monotone":
                out[t] = np.maximum(isotonic_regression(H[t], increasing=False).x, 0.0)
        return out


def energy_constraint(dw: ArrayLike) -> HConstraints:
    """Energy conservation with solid-angle weights dw, (m,) or (p, m) (Section 4.3.1, Eq. 6), H >= 0."""
    return HConstraints(dw=np.asarray(dw, dtype=np.float64))


def value_rows(k: int, m: int, term: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows holding H[term] constant: H[term, i] - H[term, i+1] = 0 (Section 4.3.2)."""
    A = np.zeros((m - 1, k * m))
    i = np.arange(m - 1)
    A[i, term * m + i] = 1.0
    A[i, term * m + i + 1] = -1.0
    return A, np.zeros(m - 1), np.zeros(m - 1)


def monotone_rows(k: int, m: int, term: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows making H[term] non-increasing: H[term, i+1] - H[term, i] <= 0 (Section 4.3.2)."""
    A = np.zeros((m - 1, k * m))
    i = np.arange(m - 1)
    A[i, term * m + i + 1] = 1.0
    A[i, term * m + i] = -1.0
    return A, np.full(m - 1, -np.inf), np.zeros(m - 1)


def brdf_constraints(k: int, m: int, constant_term: Optional[int] = 0,
                     monotone_terms: Sequence[int] = (1,),
                     dw: Optional[np.ndarray] = None) -> HConstraints:
    """Value (term `constant_term` constant) and monotone constraints for the BRDF level.

    H is (k, m) with m samples of theta_h in increasing order (Section 4.3.2).
    """
    for t in ([] if constant_term is None else [constant_term]) + list(monotone_terms):
        if not 0 <= t < k:
            raise ISTError(f"term index {t} is out of range for {k} terms")
    if constant_term is not None and constant_term in monotone_terms:
        raise ISTError("one term cannot be both the constant term and a monotone term")
    parts = ([value_rows(k, m, constant_term)] if constant_term is not None else []) + \
        [monotone_rows(k, m, t) for t in monotone_terms]
    if not parts or m < 2:
        return HConstraints(dw=dw)
    A = np.concatenate([p[0] for p in parts])
    l = np.concatenate([p[1] for p in parts])
    u = np.concatenate([p[2] for p in parts])
    # The same set as a cone h = T y, y >= 0 (exact H-steps when the dense QP is inaccurate).
    cone = None if dw is not None else tuple(
        "constant" if t == constant_term else "monotone" if t in monotone_terms else "free" for t in range(k))
    return HConstraints(dw=dw, A=A, l=l, u=u, cone=cone)
