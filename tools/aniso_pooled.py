"""Issue 15, section 1: why SACLS splits a material whose tangent turns, and how the
pooled weights (ist_addon/pooled.py) fare from several starts, on a capture with truth.

1. The per-texel matrix (matrix.subsample, grid mode, 50 cells a texel, in the frames
   chosen): its relative residual with W fixed to the true masks (H by weighted least
   squares) against SACLS's own (K = the number of masks).  When the true masks fit
   worse, no optimiser of that objective finds them.
2. The pooled samples (pooled.pool) on the anisotropic grid: pooled.pooled_acls from
   the true masks, from SACLS's W, from a random W and from the Ward k-means start
   (pooled.ward_start), each on the 64 x 64 grid alone and through
   pooled.coarse_to_fine; the separation (tools/roundtrip.matched_correlations, mean
   Pearson r of each true mask with its weight map) of each result.

Frames: the truth (flat normals, truth/tangents.exr), or Section 5's Ward frames with
the tangents filled where the lobe is round (normals/tangent_fill.py), as decompose
uses them; --no-fill keeps the Ward tangents.  Measured on the virtual gantry's aniso4
(48 x 48, 12 x 24 plan; bench/bench_fidelity.py's capture), Ward frames, filled:
matrix residual with the true masks 0.48 against SACLS's 0.37 (separation 0.45);
pooled from the Ward start: 0.904 on the 64 grid alone, 0.983 coarse to fine; from the
true masks 0.951 / 0.985; from SACLS's W 0.255 / 0.57 (5 min).

    .venv/bin/python tools/aniso_pooled.py CAPTURE [--frames truth|ward] [--no-fill]
        [--starts truth,sacls,random,ward]
"""

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tools")]

from ist_addon import matrix, pooled  # noqa: E402
from ist_addon.alternate import texel_frames  # noqa: E402
from ist_addon.capture import load_capture  # noqa: E402
from ist_addon.decompose import rows_for_fit  # noqa: E402
from ist_addon.factor import sacls  # noqa: E402
from ist_addon.grid import AnisoGrid  # noqa: E402
from ist_addon.imageio import read_pixels  # noqa: E402
from ist_addon.normals.tangent_fill import fill_tangents  # noqa: E402
from ist_addon.options import DecomposeOptions  # noqa: E402
from ist_addon.progress import as_progress  # noqa: E402
from roundtrip import load_truth, matched_correlations  # noqa: E402


def separation(W, flat, masks):
    K, (H, Wd) = W.shape[1], masks.shape[1:]
    maps = np.zeros((K, H * Wd))
    maps[:, flat] = W.T
    s = matched_correlations(maps.reshape(K, H, Wd), masks)
    return round(float(np.mean([r for *_, r in s])), 3), [round(r, 2) for *_, r in s]


def matrix_question(cap, grid, masks, normals, tangents, opts):
    """(true-mask residual, SACLS residual, SACLS's W, the sub-matrix's flat texels)."""
    sub, _ = matrix.subsample(cap, n_columns=50, n_rows=2, mode="grid", grid=grid,
                              normals=normals, tangents=tangents)
    Vf, Cf = rows_for_fit(sub.V, sub.C, "brdf")
    C = np.ones_like(Vf) if Cf.min() >= 1 else Cf
    flat = sub.texels[:, 0].astype(np.int64) * cap.width + sub.texels[:, 1]
    K = len(masks)
    Wt = np.stack([m.ravel()[flat] for m in masks], axis=1)

    def resid(W):
        H = np.stack([np.linalg.solve((W * C[:, j:j + 1]).T @ W + 1e-9 * np.eye(K),
                                      (W * C[:, j:j + 1]).T @ Vf[:, j]) for j in range(Vf.shape[1])], 1)
        return float(np.sqrt((C * (Vf - W @ H) ** 2).sum() / (C * Vf ** 2).sum()))
    fit = sacls(Vf, K, opts.lam, opts.mu, C=None if Cf.min() >= 1 else Cf, seed=opts.seed)
    return resid(Wt), resid(fit.W), fit.W, flat


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("capture", type=Path)
    ap.add_argument("--frames", choices=("truth", "ward"), default="ward")
    ap.add_argument("--no-fill", action="store_true", help="keep the Ward tangents where the lobe is round")
    ap.add_argument("--starts", default="truth,sacls,random,ward")
    a = ap.parse_args(argv)
    cap, masks = load_capture(a.capture), load_truth(a.capture)
    opts, grid, K = DecomposeOptions().validate(), AnisoGrid(), len(masks)
    normals, tangents, obs = texel_frames(cap, as_progress(None))
    if a.frames == "truth":
        tangents = read_pixels(a.capture / "truth" / "tangents.exr").rgb.astype(np.float32)
        normals = np.zeros_like(tangents)
        normals[..., 2] = 1.0
    elif not a.no_fill:
        tangents = fill_tangents(normals, tangents, obs.index, obs.anisotropy)
    t_res, s_res, W_sacls, flat_sub = matrix_question(cap, grid, masks, normals, tangents, opts)
    print(f"matrix ({a.frames} frames): true-mask residual {t_res:.4f}, SACLS residual {s_res:.4f}, "
          f"SACLS separation {separation(W_sacls, flat_sub, masks)}", flush=True)
    raw = matrix.raw_samples(cap, grid, normals, tangents)
    flat = raw.tex[:, 0].astype(np.int64) * cap.width + raw.tex[:, 1]
    at = np.searchsorted(flat, flat_sub)
    W_s = np.zeros((len(flat), K))
    W_s[at] = W_sacls
    starts = {"truth": lambda: np.stack([m.ravel()[flat] for m in masks], axis=1),
              "sacls": lambda: W_s,
              "random": lambda: np.random.default_rng(0).dirichlet(np.ones(K), len(flat)),
              "ward": lambda: pooled.ward_start(pooled.texel_features(obs.index, obs.ward, flat),
                                                K, opts.seed)}
    P = pooled.pool(raw, grid)
    print(f"pooled: {len(P.t)} samples in {P.n_cells} of {grid.n_cells} cells", flush=True)
    for name in a.starts.split(","):
        W0 = starts[name]()
        one = pooled.pooled_acls(P, W0, opts.lam, opts.mu, opts.n_columns)
        both, _ = pooled.coarse_to_fine(raw, grid, W0, opts.lam, opts.mu, opts.n_columns)
        print(f"start {name} {separation(W0, flat, masks)}: 64 grid {separation(one.W, flat, masks)} "
              f"(rms {one.rms:.4f}), coarse to fine {separation(both.W, flat, masks)} "
              f"(rms {both.rms:.4f})", flush=True)


if __name__ == "__main__":
    main()
