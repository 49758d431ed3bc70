"""ACLS and SACLS: alternating constrained least squares (Section 4.2).

    acls:  min |C (V - W H)|^2                       W >= 0, H in the constraint set
    sacls: min |C (V - W H)|^2 + sum_r [lam sum_{i != j_r} W_ri^2 + mu (1 - sum_i W_ri)^2]

(Section 4.2.1; Section 4.2.2, Eq. 3-5; confidence weights Section 4.4.1, Eq. 7.)
lam and mu are given in units of the variance of V. Each half-step solves its
subproblem exactly, so the objective, recorded after every half-step, never increases.
Both start from W and H inside the feasible region (Section 4.4.3: k-means centres).
"""

import numbers
from typing import Any, Optional, Sequence, Union

import numpy as np

from ..errors import ISTError
from ..hints import ArrayLike, Seed
from .constraints import HConstraints
from .kmeans import kmeans
from .result import Factorization
from .source import CHUNK_ROWS, array_chunks, as_array2d
from .steps import DENSE_MAX_VARS, HStats, WStep, h_step, penalty, scale_invariant, scale_step


def as_rng(seed):
    """A numpy Generator from an int seed or a Generator."""
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is None or isinstance(seed, numbers.Integral):
        return np.random.default_rng(seed)
    raise ISTError(f"seed must be an int or a numpy.random.Generator; got {type(seed).__name__}")


def check_inputs(V, k, C=None, lam=0.0, mu=0.0, tol=1e-5, max_iter=200):
    """Validate once at the top; returns V, C (arrays) with clear ISTError messages."""
    V = as_array2d(V, "V")
    n, m = V.shape
    if not isinstance(k, numbers.Integral) or k < 1:
        raise ISTError(f"k (number of terms) must be an integer >= 1; got {k!r}")
    if k > min(n, m):
        raise ISTError(f"k = {k} terms is more than min(rows, columns) = {min(n, m)} of V")
    for name, val in (("lam", lam), ("mu", mu)):
        if not np.isfinite(val) or val < 0:
            raise ISTError(f"{name} must be finite and >= 0 (in units of the variance of V); got {val!r}")
    if not (tol > 0) or not np.isfinite(tol):
        raise ISTError(f"tol must be > 0; got {tol!r}")
    if not isinstance(max_iter, numbers.Integral) or max_iter < 1:
        raise ISTError(f"max_iter must be an integer >= 1; got {max_iter!r}")
    if C is not None:
        C = as_array2d(C, "C")
        if C.shape != V.shape:
            raise ISTError(f"C has shape {C.shape}; it must match V, {V.shape}")
    return V, C


def check_scale(lam, mu, cons):
    """Refuse lam > 0 with mu = 0 when H may be scaled freely (Section 4.2.2, Eq. 4).

    W diag(t), diag(1/t) H leaves W H unchanged, and lam sum_{i != j} w_i^2 falls as t^2:
    only mu (1 - sum w)^2 fixes the scale of W, so without it the objective has no
    minimum and W shrinks towards 0 (H grows) at every iteration. An upper bound on H
    (energy, Section 4.3.1) also fixes the scale, so it is allowed there.
    """
    if lam > 0 and mu == 0 and cons.dw is None and scale_invariant(cons):
        raise ISTError(
            f"lam = {lam:g} with mu = 0: the sparsity term lam * sum_(i != j) w_i^2 (Section 4.2.2) "
            "has no minimum without the sum-to-one term, since scaling W down and H up leaves W H "
            "unchanged and lowers it without limit, so W collapses to zero; give mu > 0 "
            "(the default is mu = lam = 100) or lam = 0 (plain ACLS)")


def data_stats(V, C, chunk_rows=CHUNK_ROWS):
    """Mean and variance of V over entries with C > 0, total |C V|^2, and finiteness checks."""
    s = s2 = cnt = cv2 = 0.0
    for _, _, Vc, C2c in array_chunks(V, C, chunk_rows):
        if not np.all(np.isfinite(Vc)):
            raise ISTError("V contains NaN or infinite values; give them confidence 0 and any finite value")
        if C2c is None:
            s += Vc.sum()
            s2 += np.einsum("ij,ij->", Vc, Vc)
            cnt += Vc.size
            cv2 += np.einsum("ij,ij->", Vc, Vc)
        else:
            if not np.all(np.isfinite(C2c)):
                raise ISTError("C contains NaN or infinite values")
            mask = C2c > 0
            s += Vc[mask].sum()
            s2 += np.einsum("ij,ij->", Vc * mask, Vc)
            cnt += mask.sum()
            cv2 += np.einsum("ij,ij->", C2c * Vc, Vc)
    if C is not None:
        for i0 in range(0, C.shape[0], 16 * chunk_rows):
            if np.any(np.asarray(C[i0:i0 + 16 * chunk_rows]) < 0):
                raise ISTError(f"C (confidence) must be >= 0; rows {i0}.. have negative entries")
    if cnt == 0:
        raise ISTError("every entry of V has confidence 0: nothing to factor")
    mean = s / cnt
    var = max(s2 / cnt - mean * mean, 0.0)
    return {"mean": mean, "var_V": var, "count": cnt, "cv2": cv2}


def w_pass(V, C, W_old, W_out, H, lam, mu, chunk_rows, want_old):
    """One streamed pass: the exact W-step for H, and the statistics for the H-step.

    Writes the new W into W_out; returns (q_old, q_new, pen, stats): the objectives of
    W_old and W_out with H (minus sum c^2 v^2; q_old only if want_old), their penalty.
    """
    k, m = H.shape
    weighted = C is not None
    ws = WStep(H, lam, mu, weighted)
    stats = HStats(k, m, weighted)
    q_old = q_new = pen = 0.0
    for i0, i1, Vc, C2c in array_chunks(V, C, chunk_rows):
        Wc, G0, B0 = ws.solve(Vc, C2c)
        if want_old:
            q_old += ws.quad(W_old[i0:i1], G0, B0) + penalty(W_old[i0:i1], lam, mu).sum()
        p = penalty(Wc, lam, mu).sum()
        q_new += ws.quad(Wc, G0, B0) + p
        pen += p
        W_out[i0:i1] = Wc
        stats.add(Wc, Vc, C2c)
    return q_old, q_new, pen, stats


def alternate(V, C, W, H, lam, mu, cons, tol, max_iter, cv2, chunk_rows=CHUNK_ROWS, trace=None,
              extrapolate=True):
    """Run the alternation from a feasible (W, H). lam, mu absolute. Returns the state.

    The objective is recorded at the start (if `trace` is empty) and after every
    half-step (and after the SACLS rescaling step, see steps.scale_step). Stops when an
    iteration lowers it by less than tol (relative).

    Extrapolation (an acceleration, not in the paper): each W-step is first tried from
    H + beta (H - H_previous), moved into the feasible set; it is kept only if the
    objective is lower than the current one, else the plain W-step runs. So every
    recorded value is still no larger than the one before it.
    """
    n, m = V.shape
    trace = [] if trace is None else trace
    rejected = 0
    converged = False
    rescale = (lam > 0 or mu > 0) and scale_invariant(cons)
    extrapolate = extrapolate and not cons.dense
    W_try = np.empty_like(W) if extrapolate else None
    H_hist, beta = None, 0.5
    it = 0
    for it in range(1, max_iter + 1):
        accepted = False
        if extrapolate and H_hist is not None and trace:
            H_try = cons.project(H + beta * (H - H_hist))
            _, q_new, pen, stats = w_pass(V, C, W, W_try, H_try, lam, mu, chunk_rows, False)
            if cv2 + q_new < trace[-1]:
                accepted = True
                W, W_try = W_try, W
                H_hist, H = H, H_try
                beta = min(1.5 * beta, 4.0)
            else:
                beta = max(0.5 * beta, 0.1)
        if not accepted:
            q_old, q_new, pen, stats = w_pass(V, C, W, W, H, lam, mu, chunk_rows, not trace)
            if not trace:
                trace.append(cv2 + q_old)
            H_hist = H
        start = trace[-1]
        trace.append(cv2 + q_new)
        H, f_h, kept = h_step(stats, H, cons)
        rejected += kept
        trace.append(cv2 + 2.0 * f_h + pen)
        if rescale:
            W, H, pen2 = scale_step(W, H, lam, mu, cons)
            trace.append(cv2 + 2.0 * f_h + pen2)
        if start - trace[-1] <= tol * max(abs(start), 1e-300):
            converged = True
            break
    return W, H, trace, it, converged, rejected


def initial_bases(V, C, k, cons, rng, init, n_restarts, kmeans_k, kmeans_sample, stats):
    """Feasible starting bases H0 (Section 4.4.3): subsets of k-means centres, or random."""
    n, m = V.shape
    if init == "random":
        return [cons.project(rng.uniform(0.0, 2.0 * max(stats["mean"], 1e-12), (k, m)))
                for _ in range(n_restarts)]
    if init != "kmeans":
        raise ISTError(f"init must be 'kmeans', 'random' or a pair (W0, H0); got {init!r}")
    rows = np.arange(n) if n <= kmeans_sample else np.sort(rng.choice(n, kmeans_sample, replace=False))
    X = np.asarray(V[rows], dtype=np.float64)
    Wt = None if C is None else np.asarray(C[rows], dtype=np.float64) ** 2
    n_c = max(k, min(kmeans_k, X.shape[0]))
    centres, _ = kmeans(X, n_c, rng, Wt)
    return [cons.project(np.maximum(centres[np.sort(rng.choice(n_c, k, replace=False))], 0.0))
            for _ in range(n_restarts)]


def sacls(V: np.ndarray, k: int, lam: float = 0.0, mu: float = 0.0, C: Optional[np.ndarray] = None,
          constraints: Optional[HConstraints] = None,
          init: Union[str, Sequence[ArrayLike]] = "kmeans", seed: Seed = 0, tol: float = 1e-5,
          max_iter: int = 200, n_restarts: int = 4, restart_iters: Optional[int] = 5,
          kmeans_k: int = 20, kmeans_sample: int = 5000, sample_rows: int = 16384,
          extrapolate: bool = True, chunk_rows: int = CHUNK_ROWS,
          method: str = "sacls") -> Factorization:
    """Sparse ACLS (Section 4.2.2, Eq. 3-5) with confidence C (Section 4.4.1) and constraints on H.

    V: (n, m) array (float32 recommended; memory maps work). k: number of terms.
    lam, mu: sparsity and sum-to-one weights in units of the variance of V.
    C: (n, m) confidence, 0 = missing. constraints: HConstraints (default H >= 0).
    init: 'kmeans' (k-means with kmeans_k centres on up to kmeans_sample rows, then
    n_restarts random subsets of k centres, Section 4.4.3), 'random', or (W0, H0).
    Each restart runs restart_iters iterations on those rows (None: every restart runs
    to convergence on the sample); the one with the lowest objective then runs to
    convergence (tol: relative decrease per iteration).
    When n > sample_rows, the k-means, the restarts and that first solve use a random
    sample of sample_rows rows (Section 4.4.2); the solve then continues on all rows
    from the sample's H until the tolerance holds on the full data. The returned
    objective trace is the full-data one. extrapolate: try extrapolated W-steps, kept
    only when they lower the objective (see alternate).
    """
    V, C = check_inputs(V, k, C, lam, mu, tol, max_iter)
    n, m = V.shape
    rng = as_rng(seed)
    cons = (constraints or HConstraints())
    if not isinstance(cons, HConstraints):
        raise ISTError("constraints must be an HConstraints")
    cons = cons.checked(k, m)
    check_scale(lam, mu, cons)
    if cons.dense and k * m > DENSE_MAX_VARS:
        raise ISTError(f"general constraints on H are solved densely: k*m = {k * m} exceeds {DENSE_MAX_VARS}; "
                       "subsample the columns (Section 4.4.2) or use only bounds and energy constraints")
    if not isinstance(n_restarts, numbers.Integral) or n_restarts < 1:
        raise ISTError(f"n_restarts must be an integer >= 1; got {n_restarts!r}")
    stats = data_stats(V, C, chunk_rows)
    lam_a, mu_a = lam * stats["var_V"], mu * stats["var_V"]
    args = (lam_a, mu_a, cons, tol)
    ex = dict(extrapolate=extrapolate)
    if isinstance(init, (tuple, list)):
        W0, H0 = (np.asarray(a, dtype=np.float64) for a in init)
        if W0.shape != (n, k) or H0.shape != (k, m):
            raise ISTError(f"init (W0, H0) must have shapes {(n, k)} and {(k, m)}; got {W0.shape}, {H0.shape}")
        W, H, trace, it, conv, rej = alternate(V, C, np.maximum(W0, 0.0), cons.project(H0), *args, max_iter,
                                               stats["cv2"], chunk_rows, **ex)
        sub = sample_iters = None
    else:
        # Coarse to fine (Section 4.4.2): k-means, restart screening and a first solve on a row sample.
        sub = None if n <= sample_rows else np.sort(rng.choice(n, sample_rows, replace=False))
        Vs = V if sub is None else np.asarray(V[sub])
        Cs = None if C is None else (C if sub is None else np.asarray(C[sub]))
        st_s = stats if sub is None else data_stats(Vs, Cs, chunk_rows)
        ns = Vs.shape[0]
        H0s = initial_bases(Vs, Cs, k, cons, rng, init, n_restarts, kmeans_k, kmeans_sample, st_s)
        if len(H0s) > 1 and restart_iters is not None:
            # Screen the restarts on kmeans_sample random rows of the sample.
            rr = slice(None) if ns <= kmeans_sample else np.sort(rng.choice(ns, kmeans_sample, replace=False))
            Vr = Vs[rr]
            Cr = None if Cs is None else Cs[rr]
            st_r = st_s if Vr.shape[0] == ns else data_stats(Vr, Cr, chunk_rows)
            runs = [alternate(Vr, Cr, np.full((Vr.shape[0], k), 1.0 / k), H0, *args, min(restart_iters, max_iter),
                              st_r["cv2"], chunk_rows, **ex) for H0 in H0s]
            H0s = [min(runs, key=lambda r: r[2][-1])[1]]
        runs = [alternate(Vs, Cs, np.full((ns, k), 1.0 / k), H0, *args, max_iter, st_s["cv2"], chunk_rows, **ex)
                for H0 in H0s]
        W, H, trace, it, conv, rej = min(runs, key=lambda r: r[2][-1])
        sample_iters = it if sub is not None else None
        if sub is not None:
            W, H, trace, it, conv, rej2 = alternate(V, C, np.full((n, k), 1.0 / k), H, *args, max_iter,
                                                    stats["cv2"], chunk_rows, **ex)
            rej += rej2
    best = (W, H, trace, it, conv, rej)
    W, H, trace, it, conv, rej = best
    pen = float(penalty(W, lam_a, mu_a).sum())
    rms = float(np.sqrt(max(trace[-1] - pen, 0.0) / stats["count"]))
    params = dict(k=k, lam=lam, mu=mu, lam_abs=lam_a, mu_abs=mu_a, var_V=stats["var_V"], tol=tol,
                  max_iter=max_iter, init=init if isinstance(init, str) else "given", n_restarts=n_restarts,
                  restart_iters=restart_iters, kmeans_k=kmeans_k, h_step_rejected=rej,
                  sample_rows=None if sub is None else len(sub), sample_iters=sample_iters,
                  extrapolate=extrapolate,
                  constraints=cons, weighted=C is not None)
    return Factorization(W.astype(np.float32), H, [float(t) for t in trace], it, conv, method, params, rms)


def acls(V: np.ndarray, k: int, C: Optional[np.ndarray] = None,
         constraints: Optional[HConstraints] = None, **kw: Any) -> Factorization:
    """Alternating constrained least squares (Section 4.2.1): sacls with lam = mu = 0."""
    return sacls(V, k, 0.0, 0.0, C=C, constraints=constraints, method="acls", **kw)
