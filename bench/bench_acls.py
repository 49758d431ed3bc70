"""`make bench-acls`: speed and memory of the SACLS core on a 262,144 x 150 matrix, k = 4.

A script, not a test: the machine is shared and noisy, so cheap timings are repeated and
their medians quoted. Measured in one run:
  (a) one product V @ H.T (float32, as the data is stored);
  (b) one SACLS W-update over all rows and all choices of j (Section 4.2.2), including
      its own pass over V; goal <= 10x (a);
  (c) a full SACLS solve to tolerance against scikit-learn NMF (solver='cd',
      init='nndsvda', its default tol=1e-4) on the same matrix; goals: time <= 0.2x,
      RMS <= 1.05x NMF's. SACLS uses tol=1e-4 on the relative decrease of its objective
      per iteration (sklearn's tol is relative to the initial error, checked every 10
      iterations, so the two are of the same looseness); RMS is computed the same way
      for both, over all entries;
  (d) peak memory of the SACLS solve; goal <= 3x the size of V.
The last line is machine-readable.
"""

import statistics
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ist_addon.factor import sacls, w_update  # noqa: E402

N, M, K = 262144, 150, 4
LAM, MU, TOL = 0.2, 10.0, 1e-4     # lam, mu in units of var(V); tol: relative decrease per iteration
SEED = 0


def make_data(seed=SEED):
    """Soft, sparse weights (Dirichlet 0.15, rows sum to 1) and peaky positive basis rows, 1% noise."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0, 1, M)
    H0 = np.array([0.02 + np.exp(-((x - c) / w) ** 2)
                   for c, w in zip(rng.uniform(0.1, 0.9, K), rng.uniform(0.03, 0.08, K))])
    W0 = rng.dirichlet(np.full(K, 0.15), N)
    V = np.empty((N, M), np.float32)
    for i0 in range(0, N, 16384):
        blk = W0[i0:i0 + 16384] @ H0
        V[i0:i0 + 16384] = blk + 0.01 * blk.mean() * rng.standard_normal(blk.shape)
    return V, W0, H0


def rms(V, W, H):
    """sqrt(mean((V - W H)^2)), in float64, in chunks."""
    s = 0.0
    W = np.asarray(W, np.float64)
    for i0 in range(0, V.shape[0], 16384):
        R = V[i0:i0 + 16384].astype(np.float64) - W[i0:i0 + 16384] @ H
        s += np.einsum("ij,ij->", R, R)
    return float(np.sqrt(s / V.size))


def median_time(fn, repeat):
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), ts


def main():
    V, W0, H0 = make_data()
    var_V = float(np.var(V, dtype=np.float64))
    H32 = H0.astype(np.float32)
    V @ H32.T                                    # warm up BLAS
    # (a), (b) interleaved in pairs so both see the same load; the ratio is the median over pairs.
    ts_gemm, ts_wup = [], []
    for _ in range(7):
        ts_gemm.append(median_time(lambda: V @ H32.T, 1)[0])
        ts_wup.append(median_time(lambda: w_update(V, H0, LAM, MU, var_V=var_V), 1)[0])
    t_gemm, t_wup = statistics.median(ts_gemm), statistics.median(ts_wup)
    r_w = statistics.median(w / g for w, g in zip(ts_wup, ts_gemm))

    # (c) SACLS runs once before and twice after NMF (median of 3); NMF, at ~10 s, once.
    def solve():
        return sacls(V, K, LAM, MU, seed=SEED, tol=TOL)

    t, c = time.perf_counter(), time.process_time()
    fit = solve()
    ts_sacls, cs_sacls = [time.perf_counter() - t], [time.process_time() - c]
    from sklearn.decomposition import NMF
    t, c = time.perf_counter(), time.process_time()
    nmf = NMF(n_components=K, solver="cd", init="nndsvda")
    Wn = nmf.fit_transform(V)
    t_nmf, c_nmf = time.perf_counter() - t, time.process_time() - c
    rms_nmf = rms(V, Wn, nmf.components_.astype(np.float64))
    del Wn
    for _ in range(2):
        t, c = time.perf_counter(), time.process_time()
        again = solve()
        ts_sacls.append(time.perf_counter() - t)
        cs_sacls.append(time.process_time() - c)
        assert again.objective == fit.objective, "same input and seed must give the same result"
    t_sacls = statistics.median(ts_sacls)
    rms_sacls = rms(V, fit.W, fit.H)

    # (d) tracemalloc counts every allocation numpy makes (data buffers included) from
    # start() on; V exists before, so the peak is the solve's own working memory:
    # W (n x k float64 and the float32 result), the row sample, chunk buffers, k-means.
    tracemalloc.start()
    sacls(V, K, LAM, MU, seed=SEED, tol=TOL)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    r_solve = t_sacls / t_nmf
    r_rms = rms_sacls / rms_nmf
    r_peak = peak / V.nbytes
    print(f"V: {N} x {M} float32 ({V.nbytes / 2**20:.0f} MiB), k = {K}, SACLS lam = {LAM}, mu = {MU} "
          f"(units of var(V)), tol = {TOL}")
    rows = [
        ("(a) V @ H.T, median of 7", f"{t_gemm * 1e3:9.1f} ms", ""),
        ("(b) SACLS W-update (all rows, all j), median of 7", f"{t_wup * 1e3:9.1f} ms",
         f"{r_w:.2f}x (a) (median of paired ratios)   goal <= 10"),
        ("(c) sklearn NMF cd/nndsvda", f"{t_nmf:9.2f} s",
         f"{nmf.n_iter_} iter, RMS {rms_nmf:.6f}"),
        ("(c) SACLS full solve, median of 3", f"{t_sacls:9.2f} s",
         f"{fit.n_iter} full-data iter after {fit.params['sample_iters']} on a {fit.params['sample_rows']}-row sample, "
         f"converged={fit.converged}, RMS {rms_sacls:.6f}"),
        ("    time SACLS / NMF", f"{r_solve:9.3f}", "goal <= 0.2 (wall clock)"),
        ("    CPU time SACLS / NMF (less load-sensitive)", f"{statistics.median(cs_sacls) / c_nmf:9.3f}",
         f"CPU {statistics.median(cs_sacls):.2f} s vs {c_nmf:.2f} s"),
        ("    RMS  SACLS / NMF", f"{r_rms:9.4f}", "goal <= 1.05"),
        ("(d) peak of the solve's allocations", f"{peak / 2**20:9.1f} MiB",
         f"{r_peak:.3f}x V   goal <= 3"),
    ]
    w = max(len(r[0]) for r in rows)
    for name, val, note in rows:
        print(f"{name:<{w}}  {val}  {note}")
    print(f"(timings (a): {', '.join(f'{x * 1e3:.1f}' for x in ts_gemm)} ms; "
          f"(b): {', '.join(f'{x * 1e3:.1f}' for x in ts_wup)} ms; "
          f"(c) SACLS: {', '.join(f'{x:.2f}' for x in ts_sacls)} s)")
    print(f"bench-acls: wupdate/gemm={r_w:.2f} solve/nmf={r_solve:.3f} rms/nmf={r_rms:.4f} peak/V={r_peak:.3f}")


if __name__ == "__main__":
    main()
