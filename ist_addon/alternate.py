"""Per-texel frames and the Section 5 alternation (Tree 3: normal and tangent maps).

1. texel_frames: a Ward + Lambert fit with the frame free at every texel, block by
   block of image rows (frames_block: each block reads only its rows of every image;
   at paper scale, 512 x 512 x 2,000, the full N x M x 3 stacks would be 6 GB). Each
   texel's starts and LM run on a subset of its observations (normals/subset.py), then
   a few LM iterations polish the result on all of them (fit.fit_ward).
2. factor the capture in those frames (the caller's factor step, passed in).
3. alternate: refine every texel's frame against the factored tree, factor again,
   and repeat while the error falls.

The factor step is a callable, so this module does not depend on the pipeline:
factor(normals, tangents, progress, K) -> an object with .levels ({level: K Basis}),
.weights ((K, H, W, C) maps) and .K.
"""

from dataclasses import dataclass
from functools import partial
from typing import Any, Callable, Optional

import numpy as np

from .blocks import InProcess, RowBlock, row_blocks
from .matrix import centre_dirs
from .model import Capture
from .normals import refine
from .normals import ward as WD
from .normals.fit import fit_ward
from .normals.lambert import lambertian_normals
from .normals.refine import Observations
from .normals.samples import gather_samples
from .normals.subset import select, spread_images
from .options import DecomposeOptions
from .progress import Progress
from .threads import single_thread

ISO_REFINE_MAX_ANISOTROPY = 3.0   # Ward-fit alpha ratio above which isotropic bases do not refine
SPREAD, MIRROR, BRIGHT = 48, 32, 8   # the Ward fit's observations per texel (subset.py)
SUBSET_ITERATIONS, POLISH_ITERATIONS = 30, 8    # LM on the subset, then on every observation
LAMBERT_IMAGES = 400             # images of the Lambertian start (lambert_images)
MAX_ANGLE = np.radians(65.0)      # fit_ward's max_angle: grazing samples are not fitted
BLOCK_BYTES = 1 << 27             # a block's N x M x 3 float32 stack I: 128 MiB (its
                                  # peak is ~12x that: conf, gray copies, the selection)
SCANLINE_CHUNK = 16               # EXR ZIP compresses 16 scanlines together
REFINE_BLOCK = 16384              # texels a block of refine_block
MIN_BLOCKS = 16


@dataclass(frozen=True)
class FrameFit:
    """The shared, read-only arguments of frames_block: the capture, its spread images
    (subset.spread_images; None: every texel fits every image), the subset sizes and
    the tangent axis."""

    capture: Capture
    spread: Optional[np.ndarray]
    n_mirror: int
    n_bright: int
    tangent_axis: str


def frame_fit(capture: Capture, tangent_axis: str = "wide", spread: int = SPREAD,
              mirror: int = MIRROR, bright: int = BRIGHT) -> FrameFit:
    """The FrameFit of a capture: a subset of spread + mirror + bright observations per
    texel when the capture has more images than that, else every image."""
    if capture.n_images <= spread + mirror + bright:
        return FrameFit(capture, None, 0, 0, tangent_axis)
    wi, wo = centre_dirs(capture)
    return FrameFit(capture, spread_images(wi, wo, spread), mirror, bright, tangent_axis)


def frames_block(block: RowBlock, how: FrameFit) -> tuple[np.ndarray, np.ndarray, Observations]:
    """Section 5, step 1 on the texels of one block of rows: read their rows of every
    image, choose each texel's observations (subset.select), fit Ward + Lambert with the
    frame free (fit.fit_ward).  Returns (normals (n,3), tangents (n,3), Observations of
    the subset) at the block's masked texels (Observations.index, flat)."""
    cap = how.capture
    full = gather_samples(cap, rows=slice(block.r0, block.r1))
    n_l, rho_l, _ = lambertian_normals(lambert_images(full), trim_dark=0.1, trim_bright=0.1)
    image = None
    if how.spread is not None:
        Y, w = full.gray()
        kd = 0.8 * rho_l.mean(axis=1) / np.pi
        image = select(Y, w, full.wi, full.wo, n_l, kd, how.spread, how.n_mirror, how.n_bright,
                       max_angle=MAX_ANGLE)
        del Y, w
    fit = fit_ward(full, tangent_axis=how.tangent_axis, lambert=(n_l, rho_l), max_angle=MAX_ANGLE,
                   workers=1,             # parallel blocks come from pool or Dask workers
                   iterations=SUBSET_ITERATIONS if image is not None else 100, subset=image,
                   polish_iterations=POLISH_ITERATIONS)
    ward = fit.features()
    if image is None:
        obs = Observations.from_samples(full, fit.anisotropy, ward=ward)
    elif full.shared_directions:
        obs = Observations.from_samples(full.subset(image), fit.anisotropy, wi=full.wi, wo=full.wo,
                                        image=image.astype(np.int16 if cap.n_images < 32768 else np.int32),
                                        ward=ward)
    else:
        obs = Observations.from_samples(full.subset(image), fit.anisotropy, ward=ward)
    del full
    n, t = fit.normal, fit.tangent
    bad = np.linalg.norm(n, axis=-1) < 0.5
    n[bad], t[bad] = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0)
    return n.astype(np.float32), t.astype(np.float32), obs


def lambert_images(samples):
    """The Samples the Lambertian start is fitted to (fit.py): at most LAMBERT_IMAGES
    images, evenly spaced in image order (a start and a reference for the subsets:
    photometric stereo needs far fewer than 2,000 lights)."""
    M = samples.n_images
    if M <= LAMBERT_IMAGES:
        return samples
    return samples.images(np.arange(LAMBERT_IMAGES) * M // LAMBERT_IMAGES)


def texel_frames(capture: Capture, progress: Progress, tangent_axis: str = "wide",
                 runner: Any = None) -> tuple[np.ndarray, np.ndarray, Observations]:
    """Per-texel normal and tangent maps (H, W, 3) from a Ward + Lambert fit with the
    frame free (Section 5, step 1); +z and +x outside the mask.  Also returns the
    gray observations the refinement (step 3) uses.  The work runs block by block of
    image rows (frames_block) on `runner` (blocks.py; None: in this process).
    progress reports the stage 'frames'."""
    how = frame_fit(capture, tangent_axis)
    blocks = row_blocks(capture.mask, block_texels(capture))
    n_tex = int(np.count_nonzero(capture.mask))
    progress("frames", 0.0, f"Ward fit of {n_tex} texels in {len(blocks)} block(s)")
    report = partial(_blocks_done, progress)
    # one BLAS thread, as on Dask and pool workers: OpenBLAS's threads spin on these
    # small products (4 paper-size blocks: 48.9 s with one, 51.4 s with two)
    with single_thread():
        parts = (runner or InProcess()).map(frames_block, blocks, how, progress=report)
    obs = Observations.concat([p[2] for p in parts])
    shape = (capture.height * capture.width, 3)
    n, t = np.zeros(shape, np.float32), np.zeros(shape, np.float32)
    n[:, 2], t[:, 0] = 1.0, 1.0
    n[obs.index] = np.concatenate([p[0] for p in parts])
    t[obs.index] = np.concatenate([p[1] for p in parts])
    progress("frames", 1.0, f"frames for {len(obs.index)} texels")
    H, W = capture.height, capture.width
    return n.reshape(H, W, 3), t.reshape(H, W, 3), obs


def block_texels(capture: Capture) -> int:
    """Texels a block of frames_block: its N x M stacks within BLOCK_BYTES, in whole
    16-row chunks of the image when that is at least one (each chunk decoded once), and
    at least MIN_BLOCKS blocks (progress is reported between blocks)."""
    rows = BLOCK_BYTES // (12 * capture.n_images * capture.width)
    if rows >= SCANLINE_CHUNK:
        rows -= rows % SCANLINE_CHUNK
    rows = min(rows, -(-capture.height // MIN_BLOCKS))
    return max(1, rows) * capture.width


def observations_per_texel(capture: Capture) -> int:
    """Observations a texel keeps for the refinement (its subset, or every image)."""
    return min(capture.n_images, SPREAD + MIRROR + BRIGHT)


def frames_bytes(capture: Capture) -> int:
    """Peak bytes of texel_frames (budget.py): one block's N x M stacks, their gray
    copies and the fit's (~80 B a texel-image: 725 MiB measured for 5,120 texels x
    2,000 images), and per texel the Observations of its subset (Y, w, image: 10 B an
    observation) and its frames."""
    t = int(np.count_nonzero(capture.mask))
    K = observations_per_texel(capture)
    return int(min(t, block_texels(capture)) * capture.n_images * 80 + t * (K * 10 + 200))


def _blocks_done(progress, done, total):
    progress("frames", done / total, f"Ward fit: block {done}/{total}")


def frame_error(f, B: np.ndarray, obs: Observations, level: str) -> tuple[refine.GrayModel, float]:
    """(model, refine.rms): the gray residual of every texel's observations predicted by
    the factored tree `f` at `level` in the frames B (N, 3, 3) at the observed texels."""
    model = refine.GrayModel(f.levels[level], f.weights, obs.index, use_tabular=level == "tabular",
                             grid_leaf=f.levels["tabular"][0].tabular)
    return model, refine.rms(refine.costs(model, obs, B), obs)


def frames_to_maps(B: np.ndarray, normals: np.ndarray, tangents: np.ndarray,
                   index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frames B (N, 3, 3) at the flat texels `index` -> (normal map, tangent map) (H, W, 3),
    the other texels as in `normals`, `tangents`."""
    shape = normals.shape
    n, t = normals.copy().reshape(-1, 3), tangents.copy().reshape(-1, 3)
    n[index], t[index] = B[..., 2], B[..., 0]
    return n.reshape(shape).astype(np.float32), t.reshape(shape).astype(np.float32)


def _trace_text(trace):
    return "error trace " + " -> ".join(f"{e:.5g}" for e in trace)


def _refined(step, done, total):
    """refine_subset's progress(done, total) -> the iteration's 'refine' stage."""
    step("refine", done / total, f"refine {done}/{total}")


def refine_block(block: RowBlock, width: int, model: refine.GrayModel, obs: Observations,
                 B: np.ndarray, free: np.ndarray, n_angles: int) -> tuple[np.ndarray, np.ndarray]:
    """Section 5, step 3 on the texels of one block of rows: (frames, cost after) of the
    Observations' texels in it (refine.refine_range)."""
    lo, hi = np.searchsorted(obs.index, block.flat_range(width))
    return refine.refine_range(model, obs, B, free, int(lo), int(hi), n_angles=n_angles, workers=1)


def _refine_all(run, capture_shape, model, obs, B, free, n_angles, progress):
    H, W = capture_shape
    mask = np.zeros(H * W, bool)
    mask[obs.index] = True
    blocks = row_blocks(mask.reshape(H, W), REFINE_BLOCK)
    parts = run.map(refine_block, blocks, W, model, obs, B, free, n_angles, progress=progress)
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def alternate(f, normals: np.ndarray, tangents: np.ndarray, obs: Observations, factor: Callable,
              opts: DecomposeOptions, anisotropic: bool, progress: Progress,
              iteration_stages: list[tuple[str, float]], runner: Any = None) -> tuple:
    """Section 5, steps 2-3 repeated: from `f`, the capture factored in the Ward frames,
    refine every texel's normal (and, on the anisotropic grid, tangent) against the
    factored bases (normals/refine.py), factor again, until the error falls by less than
    opts.normal_tol (relative) or after opts.normal_iterations refinements.

    The error is frame_error: the gray residual of every texel's observations predicted
    by the tree at opts.levels in its frames.  The state with the lowest error is kept.
    progress: the alternation's run; it gets the stages 'score' (the error in the Ward
    frames), then 'iteration 1' .. 'iteration N', each a sub-run of `iteration_stages`
    ((name, weight) of 'refine', the factor step's own stages and 'score').
    runner: runs the refinement block by block of rows (refine_block; None: in process).
    Returns (factored, normals, tangents, record for tree.errors['normals']).
    """
    idx = obs.index
    B = WD.frames_from(normals.reshape(-1, 3)[idx], tangents.reshape(-1, 3)[idx])
    n_angles = 3 if anisotropic else 2
    # isotropic bases cannot explain an anisotropic lobe: those texels keep the Ward frame
    free = np.ones(len(idx), bool) if n_angles == 3 else obs.anisotropy < ISO_REFINE_MAX_ANISOTROPY
    iterations = range(1, int(opts.normal_iterations) + 1)
    weights = dict(iteration_stages)
    progress.plan([("score", weights["score"])] +
                  [(f"iteration {n}", sum(weights.values())) for n in iterations])
    progress("score", 0.0, "error in the Ward frames")
    model, err = frame_error(f, B, obs, opts.levels)
    trace, refined = [err], []
    best = (err, 0, f, normals, tangents)
    progress("score", 1.0, _trace_text(trace))
    n = 0
    for n in iterations:
        step = progress.sub(f"iteration {n}", prefix=f"iteration {n}: ").plan(iteration_stages)
        step("refine", 0.0, f"{_trace_text(trace)}; refining the frames")
        if runner is None:
            B, c1 = refine.refine_subset(model, obs, B, free, n_angles=n_angles,
                                         progress=partial(_refined, step))
        else:
            B, c1 = _refine_all(runner, normals.shape[:2], model, obs, B, free, n_angles,
                                partial(_refined, step))
        refined.append(refine.rms(c1, obs))
        normals_n, tangents_n = frames_to_maps(B, normals, tangents, idx)
        f = factor(normals_n, tangents_n, step, f.K)
        step("score", 0.0, "error in the refined frames")
        model, err = frame_error(f, B, obs, opts.levels)
        trace.append(err)
        step("score", 1.0, _trace_text(trace))
        if err < best[0]:
            best = (err, n, f, normals_n, tangents_n)
        if err > (1.0 - opts.normal_tol) * trace[-2]:
            break
    _, kept, f, normals, tangents = best
    record = {"iterations": n, "trace": trace, "refined": refined, "kept": kept, "init": "ward",
              "tol": opts.normal_tol, "angles": n_angles, "refined_texels": int(free.sum()),
              "error": f"gray RMS of I = pixel / E over confident samples, {opts.levels} level of "
                       "the tree in the texel frames"}
    return f, normals, tangents, record
