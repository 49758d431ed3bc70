"""The BRDF level (Tree 2, Section 4.3.2): rho(theta_h, rest) ~ sum_t f_t(theta_h) g_t(rest).

Rho is tabulated as (n_theta_h, n_rest) with theta_h increasing (n_rest: the theta_d,
phi_d and colour cells). ACLS factors V = Rho^T, so H holds the half-angle factors f
(one row per term) and W the difference-angle factors g^T. Constraints on H:
- value: term `constant_term` has a constant f (a lobe with uniform theta_h dependence);
- monotonicity: each term in `monotone_terms` has f non-increasing in theta_h.
Both are general rows l <= A h <= u of the H-update (Section 4.2, Eq. 2).
"""

from dataclasses import dataclass

import numpy as np

from ..errors import ISTError
from .acls import acls
from .constraints import brdf_constraints
from .result import Factorization


@dataclass
class BRDFFactors:
    """f: (n_terms, n_theta_h) half-angle factors; g: (n_terms, n_rest) difference factors.

    Each f is scaled to a maximum of 1 (the constant term is 1 everywhere), g carries the scale.
    """

    f: np.ndarray
    g: np.ndarray
    fit: Factorization

    def reconstruct(self):
        return self.f.T @ self.g


def factor_brdf(Rho, C=None, n_terms=2, constant_term=0, monotone_terms=(1,), seed=0, tol=1e-7,
                max_iter=500, n_restarts=4, **kw):
    """Factor a tabular BRDF with value and monotonicity constraints (Section 4.3.2, Fig. 9).

    Rho: (n_theta_h, n_rest); C: same shape, confidence (0 = missing, Section 4.4.1).
    constant_term: index of the term with constant f, or None; monotone_terms: indices
    of terms with non-increasing f. Extra keywords go to acls.
    """
    Rho = np.asarray(Rho)
    if Rho.ndim != 2:
        raise ISTError(f"Rho must be (n_theta_h, n_rest); got shape {Rho.shape}")
    if C is not None:
        C = np.asarray(C)
        if C.shape != Rho.shape:
            raise ISTError(f"C has shape {C.shape}; it must match Rho, {Rho.shape}")
        C = C.T
    monotone_terms = tuple(monotone_terms)
    cons = brdf_constraints(n_terms, Rho.shape[0], constant_term, monotone_terms)
    fit = acls(Rho.T, n_terms, C=C, constraints=cons, seed=seed, tol=tol, max_iter=max_iter,
               n_restarts=n_restarts, **kw)
    f = fit.H.copy()
    g = fit.W.astype(np.float64).T.copy()
    s = f.max(1)
    s = np.where(s > 0, s, 1.0)
    f /= s[:, None]
    g *= s[:, None]
    if constant_term is not None:
        f[constant_term] = f[constant_term].mean()     # equal to round-off already
    return BRDFFactors(f, g, fit)
