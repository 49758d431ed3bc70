"""Capture -> shade tree: the pipeline of Sections 3-5, one function a step.

Section 5, step 1 (--normals): per-texel frames from a Ward + Lambert fit   alternate.texel_frames
1. Reflectance matrix on ~50 subsampled columns for every texel, and full rows for
   ~100 random texels (matrix.subsample, Section 4.4.2), in the texel frames if any.
2. SACLS blending weights W for every texel (Section 4.2.2), K chosen by held-out
   error when terms='auto' (scores.choose_terms).
3. Full-resolution tabular basis BRDFs on the grid from the full rows, W fixed, with
   energy conservation (Sections 4.3.1, 4.4.2)                             levels.tabular_bases
4. Each basis BRDF -> a value-constrained (diffuse-like) term and a monotone
   (specular) term (Section 4.3.2): f_l(theta_h) g_l(theta_d, phi_d, lambda)  [2D level]
5. g_l -> s_l(theta_d, lambda) r_l(phi_d)                                    [1D level]
Section 5, steps 2-3: refine the frames against the tree, factor again     alternate.alternate
Unless --no-pbr: Blender's Principled BSDF fitted to each tabular basis on the cells the
capture measured (their confidence from step 3), and its texel maps    pbr.tree_fit.fit_tree

The errors at each level are the paper's cosine-weighted RMS (Section 7) on the full
rows' original observations (scores.level_errors).

Progress: the pipeline declares its stages with their expected costs (stage_plan), so
that one fraction rises steadily over the whole run, whatever the options.
"""

from dataclasses import asdict, dataclass, replace
from functools import partial
from typing import Any, Callable, Optional, Union

import numpy as np

from . import __version__
from .alternate import alternate, observations_per_texel, texel_frames
from .blocks import DEFAULT_TEXELS_PER_BLOCK, runner_for
from .budget import check_decompose
from .errors import ISTError
from .factor import Factorization, sacls
from .grid import AnisoGrid, IsoGrid
from .hints import Grid
from .levels import grid_rows, tabular_bases, tree_levels
from . import matrix, pooled
from .matrix import ReflectanceMatrix, subsample
from .normals.refine import Observations
from .normals.tangent_fill import fill_tangents
from .model import Capture
from .options import RUN_ONLY
from .options import DecomposeOptions as Options  # the option table; importers keep the name
from .progress import Progress, as_progress
from .scores import (TERMS_ROWS, basis_energy, choose_terms, conserve_energy, grid_level_errors,
                     level_errors)
from .tree import ShadeTree

__all__ = ["Options", "Factored", "basis_energy", "decompose", "factor", "level_scores",
           "rows_for_fit", "shade_tree", "stage_costs", "stage_plan", "weight_maps"]

ANISO_ROWS = 16         # full rows on the 1.8M-cell anisotropic grid (memory: ~22 MB a row)

# Expected seconds of each stage on 2 cores: fixed + per texel-image + per texel + per
# full row, times K for the stages in PER_TERM (terms: per K tried, on at most
# TERMS_ROWS texels). Only their ratios matter: they place the stages on the one overall
# fraction, and the heartbeat moves at the pace measured so far (progress.py).
COST = {               # fixed,  texel-image, texel,  full row
    "frames":          (3.0,    4.3e-6,      5e-4,   0.0),     # rows read, Ward fit on a subset, polish
    "read":            (0.05,   3e-7,        0.0,    0.0),     # the matrix's pass over the images
    "read_frames":     (0.05,   3e-6,        0.0,    0.0),     # the same in texel frames
    "fill":            (0.0,    0.0,         0.0,    0.025),   # grid mode: push-pull of full rows
    "refine":          (0.03,   5.5e-6,      0.0,    0.0),
    "terms":           (0.5,    0.0,         5e-4,   0.0),
    "weights":         (0.1,    0.0,         1e-5,   0.0),
    "basis":           (0.0,    0.0,         0.0,    0.012),
    "basis_obs":       (0.0,    0.0,         0.0,    0.035),   # observation rows: push-pull first
    "brdf":            (2.7,    0.0,         0.0,    0.0),     # 2D fit 1.3 s, 1D curves 1.4 s
    "score":           (0.15,   2e-7,        0.0,    0.0),
    "errors":          (0.05,   0.0,         0.0,    0.005),
    "errors_obs":      (0.02,   0.0,         0.0,    0.001),
    "pbr":             (1.5,    0.0,         2e-6,   0.0),     # per basis: its fit, lattice nodes (*)
    "pooled":          (0.0,    1e-5,        0.0,    0.0),     # per basis: pooled.py's weights (aniso4: 28 s)
    "pool_rows":       (0.0,    3e-6,        0.0,    0.0),     # splatted samples for the bases alone (ball: 3 us)
}
ANISO_COST = {         # the 64x64 w_h grid (1.8M cells): the same, where it differs
    "fill":            (0.0,    0.0,         0.0,    0.55),
    "basis":           (0.0,    0.0,         0.0,    1.1),
    "basis_obs":       (0.0,    0.0,         0.0,    1.3),
    "brdf":            (12.0,   0.0,         0.0,    0.0),
    "errors":          (0.0,    0.0,         0.0,    0.05),
}
PER_TERM = ("weights", "basis", "basis_obs", "brdf", "pbr", "pooled")
# (*) measured 0.65 s a basis (16x16 texels, 40 images, --normals on); weighed more because
# the stages before it run at about 2x their share's pace there, and the heartbeat, which
# moves at the pace so far, would cross the last stage's share before the stage ends


def stage_costs(capture: Capture, opts: Options, use_frames: bool, n_rows: int) -> dict:
    """{stage: expected seconds} of one run (COST); K: opts.terms, or 3 for 'auto'."""
    t = int(np.count_nonzero(capture.mask))
    x = (capture.n_images * t, t, n_rows)
    k = opts.terms if opts.terms != "auto" else min(3, opts.max_terms)
    table = {**COST, **ANISO_COST} if opts.grid == "anisotropic" else COST
    cost = {name: (a + b * x[0] + c * x[1] + d * x[2]) * (k if name in PER_TERM else 1)
            for name, (a, b, c, d) in table.items()}
    cost["terms"] = opts.max_terms * (COST["terms"][0] + COST["terms"][2] * min(t, TERMS_ROWS))
    seen = observations_per_texel(capture) / max(capture.n_images, 1)   # refinement: a subset
    for name in ("refine", "score"):
        cost[name] = COST[name][0] + (cost[name] - COST[name][0]) * seen
    if opts.levels == "tabular":
        cost["brdf"] = 0.0
    elif opts.levels == "2d" and opts.grid == "isotropic":
        cost["brdf"] *= 0.5                                   # no 1D curves
    if not opts.pbr:
        cost["pbr"] = 0.0
    if pooled.applies(opts.grid, opts.color_on, use_frames, t, capture.n_images):
        cost["weights"] += cost["pooled"]
    elif pooled.feeds_bases(opts.grid, opts.color_on, use_frames, capture.planar, t, capture.n_images):
        cost["basis"] += cost["pool_rows"]
    if use_frames or not (capture.all_distant and capture.planar):      # grid mode
        cost["matrix"] = cost["read_frames" if use_frames else "read"] + cost["fill"]
    else:                                                               # observations mode
        cost["fill"] = 0.0
        cost["matrix"] = cost["read"]
        cost["basis"], cost["errors"] = cost["basis_obs"], cost["errors_obs"]
    return cost


def stage_plan(capture: Capture, opts: Options, use_frames: bool, n_rows: int) -> dict:
    """The stages of a run with their expected seconds (stage_costs): {'run': [(stage,
    seconds)], 'normals': the Ward fit's, 'iteration': one Section 5 refinement's}."""
    c = stage_costs(capture, opts, use_frames, n_rows)
    factor_stages = [("matrix", c["matrix"])] + ([("terms", c["terms"])] if opts.terms == "auto" else [])
    factor_stages += [("weights", c["weights"]), ("basis", c["basis"]), ("brdf", c["brdf"])]
    iteration = [("refine", c["refine"]), ("matrix", c["matrix"]), ("weights", c["weights"]),
                 ("basis", c["basis"]), ("brdf", c["brdf"]), ("score", c["score"])]
    normals = [("frames", c["frames"])]
    run = factor_stages + [("errors", c["errors"])]
    if use_frames:
        run = [("normals", sum(w for _, w in normals))] + factor_stages + \
              [("alternation", c["score"] + opts.normal_iterations * sum(w for _, w in iteration)),
               ("errors", c["errors"])]
    if opts.pbr:
        run.append(("pbr", c["pbr"]))
    return {"run": run, "normals": normals, "iteration": iteration,
            "matrix": [("read", c["matrix"] - c["fill"]), ("fill", c["fill"])]}


# ---------------------------------------------------------------- steps 1-5 in given frames

def rows_for_fit(V: np.ndarray, C: np.ndarray, color_on: str) -> tuple[np.ndarray, np.ndarray]:
    """The matrix SACLS factors, with every column scaled to unit RMS.

    Colour on the BRDFs: a texel's row holds every (cell, channel); on the weights:
    one row per (texel, channel), so W carries colour and H is gray. Scaling column j
    by 1/d_j leaves W of an exact factorization unchanged (V D^-1 = W (H D^-1)) but
    keeps a few bright specular columns from outweighing all the others in the least
    squares, and makes lam and mu (units of var(V)) mean the same on any capture.
    """
    if color_on == "weights":
        n, m = V.shape
        V = V.reshape(n, m // 3, 3).transpose(0, 2, 1).reshape(n * 3, m // 3)
        C = C.reshape(n, m // 3, 3).transpose(0, 2, 1).reshape(n * 3, m // 3)
    d = np.sqrt(np.sum(C * V.astype(np.float64) ** 2, axis=0) / np.maximum(C.sum(axis=0), 1e-12))
    d = np.where(d > 0, d, 1.0)
    return (V / d).astype(np.float32), C


def weight_maps(sub: ReflectanceMatrix, fit: Factorization, K: int, capture: Capture,
                color_on: str) -> np.ndarray:
    """SACLS's W at the matrix's texels -> (K, H, W, C) weight maps, 0 off the mask."""
    H, W = capture.height, capture.width
    weights = np.zeros((K, H * W, 3 if color_on == "weights" else 1), np.float32)
    flat = sub.texels[:, 0].astype(np.int64) * W + sub.texels[:, 1]
    if color_on == "brdf":
        weights[:, flat, 0] = fit.W.T
    else:
        weights[:, flat, :] = fit.W.reshape(-1, 3, K).transpose(2, 0, 1)
    return weights.reshape(K, H, W, -1)


@dataclass
class Factored:
    """One pass of steps 1-5 in given frames: the matrices, SACLS and the levels."""

    sub: ReflectanceMatrix  # every texel, subsampled columns
    full: ReflectanceMatrix  # the full rows
    fit: Factorization      # the weights (SACLS)
    K: int
    scores: Optional[dict]  # terms='auto': {K: held-out RMS}
    Vg: np.ndarray          # the full rows on the grid, and their confidence
    Cg: np.ndarray
    levels: dict            # level -> K Basis (tabular, 2d, 1d down to opts.levels)
    weights: np.ndarray     # (K, H, W, C) weight maps, energy moved in (Section 4.3.1)
    conf: np.ndarray        # (K, n_cells, 3) confidence of the tabular bases' cells


def _count(progress, stage, lo, hi, d, t):
    """progress(done, total) of a loop -> [lo, hi] of `stage` (with partial)."""
    progress(stage, lo + (hi - lo) * d / max(t, 1), f"{stage} {d}/{t}")


def _images_read(matrix, d, t):
    """Progress of the matrix's pass over the images (block by block), then of the full
    rows' push-pull."""
    matrix("read", d / t, f"block {d}/{t} of texel rows")
    if d == t:
        matrix("fill", 0.0, "push-pull of the full rows")


def pooled_weights(capture: Capture, opts: Options, grid: Grid, K: int, normals, tangents,
                   ward: Observations, sub: ReflectanceMatrix, progress: Progress,
                   runner: Optional[Any], block_texels: int) -> tuple[Factorization, tuple]:
    """Step 2 by pooled.pooled_acls from the Ward start, W in the rows of `sub`; and the
    pooled samples' normal equations for step 3 (pooled.cell_stats)."""
    progress("weights", 0.0, "reading every texel's samples in its frame")
    raw = matrix.raw_samples(capture, grid, normals, tangents, runner=runner,
                             texels_per_block=block_texels)
    flat = raw.tex[:, 0].astype(np.int64) * capture.width + raw.tex[:, 1]
    W0 = pooled.ward_start(pooled.texel_features(ward.index, ward.ward, flat), K, opts.seed)
    fit, P = pooled.coarse_to_fine(raw, grid, W0, opts.lam, opts.mu, opts.n_columns, progress=lambda d, t, v:
                                   progress("weights", d / t, f"pooled ACLS with K={K}", v))
    del raw
    rows = np.searchsorted(flat, sub.texels[:, 0].astype(np.int64) * capture.width + sub.texels[:, 1])
    stats = pooled.cell_stats(P, fit.W.astype(np.float64))
    return replace(fit, W=fit.W[rows]), stats    # both row-major over the mask


def pooled_bases(capture: Capture, grid: Grid, normals, tangents, fit: Factorization,
                 sub: ReflectanceMatrix, progress: Progress, runner: Optional[Any],
                 block_texels: int) -> tuple:
    """Every texel's samples in its frame, W fixed at SACLS's: the normal equations that
    step 3 adds to the full rows' (pooled.splat_stats; pooled.py's module doc)."""
    progress("basis", 0.0, "reading every texel's samples in its frame")
    raw = matrix.raw_samples(capture, grid, normals, tangents, runner=runner,
                             texels_per_block=block_texels)
    flat = raw.tex[:, 0].astype(np.int64) * capture.width + raw.tex[:, 1]
    rows = np.searchsorted(sub.texels[:, 0].astype(np.int64) * capture.width + sub.texels[:, 1], flat)
    return pooled.splat_stats(raw, grid, fit.W[rows])


def factor(capture: Capture, opts: Options, grid: Grid, n_rows: int, normals: Optional[np.ndarray],
           tangents: Optional[np.ndarray], progress: Progress, K: Optional[int] = None,
           runner: Optional[Any] = None,
           block_texels: int = DEFAULT_TEXELS_PER_BLOCK,
           ward: Optional[Observations] = None) -> Factored:
    """Steps 1-5 in the given frames (the matrix in grid mode when there are frames; K
    given: no choice of K). progress reports matrix, terms, weights, basis and brdf.
    runner (blocks.py, default in process) runs the matrix's pass block by block.
    ward: the frames' Observations, whose Ward parameters start the pooled weights."""
    use_frames = normals is not None
    matrix = progress.sub("matrix", label="matrix").plan(
        stage_plan(capture, opts, use_frames, n_rows)["matrix"])
    matrix("read", 0.0, f"reading {capture.n_images} images")
    sub, full = subsample(capture, n_columns=opts.n_columns, n_rows=n_rows, seed=opts.seed,
                          mode="grid" if use_frames else "auto", grid=grid if use_frames else None,
                          normals=normals, tangents=tangents, progress=partial(_images_read, matrix),
                          runner=runner, texels_per_block=block_texels)
    matrix("fill", 1.0, f"{sub.V.shape[0]} x {sub.V.shape[1]} matrix, {full.V.shape[0]} full rows")
    # Step 2: the weights (Section 4.2.2).
    Vf, Cf = rows_for_fit(sub.V, sub.C, opts.color_on)
    scores = None
    if K is None and opts.terms == "auto":
        K, scores = choose_terms(Vf, Cf, opts, progress)
    elif K is None:
        K = int(opts.terms)  # type: ignore[call-overload]  # validated: a count
    stats = None
    if ward is not None and pooled.applies(grid.kind, opts.color_on, use_frames,
                                           int(np.count_nonzero(capture.mask)), capture.n_images):
        fit, stats = pooled_weights(capture, opts, grid, K, normals, tangents, ward, sub, progress,
                             runner, block_texels)
    else:
        progress("weights", 0.0, f"SACLS with K={K}")
        # Full confidence everywhere: the unweighted solver (one shared Gram) is exact and faster.
        fit = sacls(Vf, K, opts.lam, opts.mu, C=None if Cf.min() >= 1 else Cf, seed=opts.seed)
    progress("weights", 1.0, f"{fit.method}: {fit.n_iter} iterations", fit.objective[-1])
    # Step 3: W at the full rows' texels; tabular BRDFs from those rows (Section 4.4.2).
    index = {rc: i for i, rc in enumerate(map(tuple, sub.texels.tolist()))}
    rows_B = np.array([index[rc] for rc in map(tuple, full.texels.tolist())])
    W_B = fit.W[rows_B] if opts.color_on == "brdf" else fit.W.reshape(-1, 3, K)[rows_B].reshape(-1, K)
    if stats is None and pooled.feeds_bases(grid.kind, opts.color_on, use_frames, capture.planar,
                                            int(np.count_nonzero(capture.mask)), capture.n_images):
        stats = pooled_bases(capture, grid, normals, tangents, fit, sub, progress, runner, block_texels)
    progress("basis", 0.0, "resampling the full rows onto the grid")
    Vg, Cg = grid_rows(full, grid, capture)
    progress("basis", 0.25, "tabular H-steps")       # a quarter for the resampling, roughly
    rho, conf = tabular_bases(W_B, Vg, Cg, grid, opts.conf_floor, opts.color_on,
                              progress=partial(_count, progress, "basis", 0.25, 1.0), pooled=stats)
    progress("basis", 1.0, f"{K} tabular basis BRDFs on a {'x'.join(map(str, grid.shape))} grid")
    # Steps 4-5, then energy conservation at every level (Section 4.3.1).
    levels = tree_levels(rho, conf, grid, opts, progress)
    weights = weight_maps(sub, fit, K, capture, opts.color_on)
    conserve_energy(levels, weights, grid)
    return Factored(sub, full, fit, K, scores, Vg, Cg, levels, weights, conf)


def level_scores(f: Factored, capture: Capture, grid: Grid, progress,
                 runner: Optional[Any] = None) -> dict:
    """The cosine-weighted RMS of each level (Section 7): on the full rows' observations,
    or on their grid cells in grid mode (per-row work on `runner`). progress(done, total)."""
    if f.full.mode == "observations":
        return level_errors(f.levels, f.weights, capture, f.full, progress=progress)
    return grid_level_errors(f.levels, f.weights, capture, f.full, grid, f.Vg, f.Cg,
                             progress=progress, runner=runner)


def shade_tree(f: Factored, opts: Options, capture: Capture, grid: Grid, errors: dict,
               normals: Optional[np.ndarray], tangents: Optional[np.ndarray],
               normal_record: Optional[dict], capture_hash: Optional[str]) -> ShadeTree:
    """The tree at opts.levels (each basis keeps its table), with its errors, options and
    provenance (tree.json)."""
    bases = f.levels[opts.levels]
    for b, tb in zip(bases, f.levels["tabular"]):
        b.tabular = tb.tabular          # kept for reports and re-factoring
    tree = ShadeTree(weights=f.weights, bases=bases, level=opts.levels, mask=capture.mask.copy(),
                     size_m=capture.size_m, normals=normals, tangents=tangents)
    tree.errors = {"levels": errors, "sacls_rms": f.fit.rms, "terms_scores": f.scores,
                   "error_rows": int(f.full.V.shape[0])}
    if normal_record is not None:
        tree.errors["normals"] = normal_record
    what = {k: v for k, v in asdict(opts).items() if k not in RUN_ONLY}   # not where it ran
    tree.options = {**what, "terms": f.K, "terms_requested": opts.terms,
                    "grid": grid.to_dict(), "matrix_mode": f.sub.mode}
    tree.provenance = {"software": f"inverse-shade-trees {__version__}", "capture": str(capture.path),
                       "capture_hash": capture_hash, "n_images": capture.n_images,
                       "texels": [capture.height, capture.width]}
    return tree


# ---------------------------------------------------------------- the pipeline

def decompose(capture: Capture, opts: Optional[Options] = None,
              progress: Union[Progress, Callable[..., None], None] = None,
              capture_hash: Optional[str] = None,
              block_texels: int = DEFAULT_TEXELS_PER_BLOCK,
              runner: Optional[Any] = None) -> ShadeTree:
    """Decompose a loaded Capture into a ShadeTree (levels down to opts.levels).

    progress: a progress.Progress (the pipeline declares its stages on it), or an old
    style callback(stage, fraction, message='', objective=None), or None.
    The per-texel work runs in blocks of about block_texels texels (blocks.py) on
    `runner`, or on one for opts.scheduler for this call; neither changes the tree."""
    opts = (opts or Options()).validate()      # a checked copy: the caller's options stay as given
    check_decompose(capture, opts)             # refuse a run that cannot fit in memory
    if runner is not None:
        return _decompose(capture, opts, progress, capture_hash, runner, block_texels)
    with runner_for(opts.scheduler, opts.workers) as runner:      # a bad scheduler: before any work
        return _decompose(capture, opts, progress, capture_hash, runner, block_texels)


def _decompose(capture: Capture, opts: Options, progress, capture_hash: Optional[str],
               runner: Any, block_texels: int) -> ShadeTree:
    """decompose() with its runner."""
    use_frames = opts.normals == "on" or (opts.normals == "auto" and not capture.planar)
    if not capture.planar and not use_frames:
        raise ISTError(f"{capture.path}: the sample is not planar ({capture.layout} layout), so every "
                       "texel needs its own normal: use --normals auto or on")
    aniso = opts.grid == "anisotropic"
    grid = AnisoGrid() if aniso else IsoGrid()
    if aniso and opts.levels == "1d":
        opts = replace(opts, levels="2d")    # anisotropic trees stop at the 2D maps (Section 3)
    n_rows = min(opts.n_rows, ANISO_ROWS) if aniso else opts.n_rows
    plan = stage_plan(capture, opts, use_frames, n_rows)
    run = as_progress(progress).plan(plan["run"])
    factor_in = partial(factor, capture, opts, grid, n_rows, runner=runner, block_texels=block_texels)

    normals = tangents = normal_record = None
    if use_frames:                           # Section 5: frames, factor, refine and factor again
        frames = run.sub("normals", label="normals").plan(plan["normals"])
        normals, tangents, obs = texel_frames(capture, frames, opts.tangent_axis, runner=runner)
        if aniso and obs.anisotropy is not None:     # tangents where the lobe is round (tangent_fill.py)
            tangents = fill_tangents(normals, tangents, obs.index, obs.anisotropy)
        factor_in = partial(factor_in, ward=obs)
        f = factor_in(normals, tangents, run)
        f, normals, tangents, normal_record = alternate(
            f, normals, tangents, obs, factor_in, opts, aniso,
            run.sub("alternation", label="normals"), plan["iteration"], runner=runner)
        del obs
    else:
        f = factor_in(None, None, run)

    run("errors", 0.0, "errors at each level")
    errors = level_scores(f, capture, grid, partial(_count, run, "errors", 0.0, 1.0), runner)
    tree = shade_tree(f, opts, capture, grid, errors, normals, tangents, normal_record, capture_hash)
    run("errors", 1.0, "errors at each level" if opts.pbr else "done")
    if opts.pbr:
        tree.pbr = principled_fit(tree, f.conf, run)
    return tree


def principled_fit(tree: ShadeTree, conf: np.ndarray, run: Progress):
    """The Principled fit of the tree (pbr.tree_fit.fit_tree) on the cells its own capture
    measured (`conf`, step 3), or None with a warning when it cannot be fitted (too few
    measured cells): the shade tree stands without it."""
    from .errors import warn
    from .pbr.tree_fit import fit_tree
    run("pbr", 0.0, f"Principled BSDF fit of {tree.n_terms} bases")
    try:
        fit = fit_tree(tree, conf=conf, progress=lambda d, t, msg: run("pbr", d / t, msg))
    except ISTError as exc:
        warn(f"no Principled fit (pbr/): {exc}")
        fit = None
    run("pbr", 1.0, "done")
    return fit
