"""The reflectance matrix V and its confidence C (Lawrence et al. 2006, Sections 3, 4.4).

Rows are texels (those inside the capture mask, row-major), columns are
(angular cell, colour channel) pairs with column index = cell * 3 + channel; V and C
are float32.  Two ways to define the angular cells:

* **observations mode** (the default when `capture.all_distant and capture.planar`):
  every texel of a flat sample under distant lights and cameras sees the same
  (w_i, w_o) in image k, so the observations themselves are a common set of columns:
  "cell" k is image k, V = f_r = pixel / (E cos theta_i) and C = 1, or 0 where the
  pixel is saturated, masked or below the horizon.  No resampling is needed, and none
  of its blur.  `geometry.observe` is evaluated on one image row to get the per-image
  E cos(theta_i) and horizon test, which in this mode are the same for every texel,
  and applied to the texels needed (exactly what observe would return for them; see
  tests/test_matrix.py).
* **grid mode** (the default otherwise: point lights, perspective cameras, per-texel
  normals; or on request): the scattered samples of each texel are resampled onto a
  regular grid in Rusinkiewicz coordinates (grid.py: isotropic 100 x 30 x 15 or
  anisotropic 64 x 64 x 30 x 15) by push-pull with a Gaussian kernel (pushpull.py,
  Section 4.4.1).  Confidence: the clipped splat weight, 0 below the horizon.

**Streaming and memory.**  The pass over the images runs block by block of texel rows
(blocks.row_blocks; on a blocks runner: in process or as Dask tasks, issue 16): a block's
task reads only its rows of each image it needs (capture.read_image(rows=) ->
geometry.observe) and keeps accumulators of its own texels, so a task's memory is
bounded by the block size; the main process places each block's part by texel.  A
full grid for every texel (45,000 cells x 3 x 262,144 texels = 141 GB for the paper's
isotropic grid) cannot be held, so in grid mode with all texels only *subsampled*
columns are kept; they are accumulated directly (order-0 Gaussian splat into the
selected cells, pushpull.splat_into: weight and weighted value, the size of the
output); the pull step is not needed there because the columns are chosen where the
data are dense (mean confidence >= 0.5 over a 3 x 3 set of probe texels, see
select_cells); cells that a texel does not observe keep C = 0 (missing data for the
confidence-weighted ACLS).  Full grid rows (every cell) are built for a limited set of
texels (the ~100 random rows of Section 4.4.2) from their gathered raw samples,
n_images x 12 floats per texel, by the full push-pull (pushpull.resample).

**Subsampling (Section 4.4.2).**  `subsample` returns, from one pass over the images,
(a) V for every texel over ~50 qualitatively different cells or observations and
(b) full rows (every column) for ~100 random texels (seeded).  The ~50 are chosen by
deterministic farthest-point selection in (u = sqrt(2 theta_h / pi), theta_d / (pi/2),
folded phi_d on a circle) (grid.rusink_features), starting from the sample nearest the
specular peak (smallest theta_h); farthest-point then reaches the back-scatter corner
(theta_d ~ 0, large theta_h), normal incidence and grazing angles before it fills in
between.
"""

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from .blocks import DEFAULT_TEXELS_PER_BLOCK, InProcess, RowBlock, row_blocks
from .errors import ISTError
from .grid import IsoGrid, make_grid, rusink_features
from .hints import Grid, Progress
from .model import Capture
from .pushpull import (KeptTaps, centre_preweight, horizon_ok, preweight, resample, splat,
                       splat_into)
from .rusink import fold_phi_d, frame_axes, in_frame, to_rusink

MODES = ("auto", "observations", "grid")
DEFAULT_MAX_BYTES = 3 << 30      # refuse V + C larger than this (3 GiB)


@dataclass
class ReflectanceMatrix:
    """V (n, m) and C (n, m) float32; column j = cell j // 3, channel j % 3."""

    V: np.ndarray
    C: np.ndarray
    texels: np.ndarray          # (n, 2) int32 (row, col)
    cells: np.ndarray           # (m // 3,) int64: image index or flat grid cell index
    mode: str                   # 'observations' | 'grid'
    angles: np.ndarray          # (m // 3, 3) float64 (theta_h, theta_d, phi_d) of each cell
    grid: Optional[object] = None
    dw: Optional[np.ndarray] = None      # (m // 3,) grid cell solid-angle weights (grid.py)
    info: dict = field(default_factory=dict)

    @property
    def shape(self):
        return self.V.shape

    @property
    def channel(self):
        """(m,) channel of each column."""
        return np.tile(np.arange(3, dtype=np.int8), len(self.cells))

    @property
    def column_cells(self):
        """(m,) cell (image or grid cell) of each column."""
        return np.repeat(self.cells, 3)


def farthest_point(features, n, start=0):
    """Deterministic farthest-point selection of n rows of `features` (k, d)."""
    f = np.asarray(features, dtype=np.float64)
    k = len(f)
    n = min(int(n), k)
    if n <= 0:
        return np.zeros(0, dtype=np.int64)
    chosen = [int(start)]
    d = np.sum((f - f[start]) ** 2, axis=1)
    for _ in range(n - 1):
        j = int(np.argmax(d))
        if d[j] <= 0:
            break
        chosen.append(j)
        d = np.minimum(d, np.sum((f - f[j]) ** 2, axis=1))
    return np.array(chosen, dtype=np.int64)


def _resolve_mode(capture, mode):
    if mode not in MODES:
        raise ISTError(f"unknown matrix mode {mode!r} (expected one of {', '.join(MODES)})")
    if mode == "auto":
        return "observations" if (capture.all_distant and capture.planar) else "grid"
    if mode == "observations" and not (capture.all_distant and capture.planar):
        raise ISTError(f"{capture.path}: observations mode needs distant lights and cameras over "
                       "a planar sample (every texel must see the same directions); use grid mode")
    return mode


def centre_dirs(capture):
    """(wi, wo) (n_images, 3) toward each emitter from the centre of the sample."""
    from .geometry import directions
    z = np.zeros((1, 3))
    wi = np.array([directions(e.light, z)[0][0] for e in capture.entries])
    wo = np.array([directions(e.view, z)[0][0] for e in capture.entries])
    return wi, wo



def observation_angles(capture):
    """(n_images, 3) (theta_h, theta_d, folded phi_d) of each image at the sample centre."""
    th, _, td, pd = to_rusink(*centre_dirs(capture))
    return np.stack([th, td, fold_phi_d(pd)], axis=1)


def select_observations(capture, n_columns=50):
    """Indices of ~n_columns images spread over (theta_h, theta_d, phi_d) (Section 4.4.2)."""
    wi, wo = centre_dirs(capture)
    ok = np.nonzero((wi[:, 2] > 0) & (wo[:, 2] > 0))[0]
    if len(ok) == 0:
        raise ISTError(f"{capture.path}: no image has both the light and the camera above the horizon")
    th, _, td, pd = to_rusink(wi[ok], wo[ok])
    feats = rusink_features(th, td, fold_phi_d(pd))
    sel = ok[farthest_point(feats, n_columns, start=int(np.argmin(th)))]
    return np.sort(sel)


def _probe_texels(capture, n=3):
    """Up to n x n texels spread over the sample (inside the mask when possible)."""
    H, W = capture.height, capture.width
    rr = np.unique(np.linspace(0, H - 1, n + 2)[1:-1].round().astype(int))
    cc = np.unique(np.linspace(0, W - 1, n + 2)[1:-1].round().astype(int))
    t = np.array([(r, c) for r in rr for c in cc])
    inside = capture.mask[t[:, 0], t[:, 1]]
    return t[inside] if inside.any() else t


def select_cells(capture, grid, n_columns=50, sigma=0.5, w_full=1.0):
    """Indices of ~n_columns grid cells that are densely observed and spread over
    (theta_h, theta_d, phi_d) (Section 4.4.2).

    Coverage is measured from the capture metadata alone (no pixels): the directions
    every image gives at a 3 x 3 set of probe texels are splatted (order 0); a cell's
    score is its mean clipped weight over the probes.  Candidates are the cells above
    the horizon with score >= 0.5 (or, if fewer than n_columns, the best-scored ones);
    farthest-point selection among them starts at the smallest theta_h.
    """
    from .geometry import directions, texel_positions
    probes = _probe_texels(capture)
    pos = texel_positions(capture)[probes[:, 0], probes[:, 1]]
    wis, wos, tex = [], [], []
    for e in capture.entries:
        wi, _ = directions(e.light, pos)
        wo, _ = directions(e.view, pos)
        wis.append(wi)
        wos.append(wo)
        tex.append(np.arange(len(probes)))
    wi, wo, tex = np.concatenate(wis), np.concatenate(wos), np.concatenate(tex)
    ok = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    if not ok.any():
        raise ISTError(f"{capture.path}: no image has both the light and the camera above the horizon")
    x = grid.coords(wi[ok], wo[ok])
    one = np.ones((int(ok.sum()), 1))
    W, _ = splat(x, one, one, grid.shape, grid.periodic, tex=tex[ok], n_tex=len(probes),
                 sigma=sigma, order=0)
    score = np.minimum(W[:, :, 0] / w_full, 1.0).mean(axis=0) * horizon_ok(grid)
    good = np.nonzero(score >= 0.5)[0]
    if len(good) < n_columns:
        order = np.argsort(-score, kind="stable")
        good = np.sort(order[:max(n_columns, len(good))][score[order[:max(n_columns, len(good))]] > 0])
    if len(good) == 0:
        raise ISTError(f"{capture.path}: no grid cell is observed")
    feats = grid.features()[good]
    start = int(np.argmin(feats[:, 0]))
    return np.sort(good[farthest_point(feats, n_columns, start=start)])


def _texels(capture, rows):
    H, W = capture.height, capture.width
    if rows is None:
        r, c = np.nonzero(capture.mask)
        return np.stack([r, c], axis=1).astype(np.int32)
    rows = np.asarray(rows)
    if rows.ndim == 2 and rows.shape[1] == 2:
        t = rows.astype(np.int64)
    elif rows.ndim == 1:
        t = np.stack(np.divmod(rows.astype(np.int64), W), axis=1)
    else:
        raise ISTError("rows must be flat texel indices (n,) or (row, col) pairs (n, 2)")
    if len(t) and (t.min() < 0 or t[:, 0].max() >= H or t[:, 1].max() >= W):
        raise ISTError(f"rows: texel outside the {W}x{H} image")
    return t.astype(np.int32)


def random_texels(capture, n_rows=100, seed=0):
    """(n, 2) sorted random mask texels (seeded), for the full rows of Section 4.4.2."""
    r, c = np.nonzero(capture.mask)
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(len(r), size=min(int(n_rows), len(r)), replace=False))
    return np.stack([r[pick], c[pick]], axis=1).astype(np.int32)


def _check_size(n, m, max_bytes, what, hint=None):
    need = 2 * 4 * int(n) * int(m)
    if need > max_bytes:
        hint = hint or ("use the Section 4.4.2 subsampling (columns='subsample' or subsample()) "
                        "or fewer rows")
        raise ISTError(f"{what}: V and C would take {need / 2**30:.1f} GiB ({n} rows x {m} "
                       f"columns, limit max_bytes={max_bytes / 2**30:.1f} GiB); {hint}")


class _Frames:
    """Per-texel local frames for grid mode (planar: the sample frame), of the image rows
    from r0 on (a block's rows, or the whole image). The frames (t, b, n) are made once
    (rusink.frame_axes); each image's directions are then three dot products a texel."""

    def __init__(self, normals, tangents, r0=0):
        self.n = None if normals is None else np.asarray(normals, dtype=np.float64)
        t = None if tangents is None else np.asarray(tangents, dtype=np.float64)
        self.r0 = r0
        self.axes = self.unit = None
        if self.n is None and t is None:
            return
        n = np.broadcast_to([0.0, 0.0, 1.0], t.shape) if self.n is None else self.n
        if t is None:
            t = np.where(np.abs(n[..., :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        self.width = n.shape[1]
        # (P, 3) each, stored component by component (contiguous columns for in_frame)
        self.axes = [np.ascontiguousarray(a.reshape(-1, 3).T).T for a in frame_axes(n, t)]

    def local(self, v, q):
        """Directions v (m, 3) at the pixels q (flat indices, or a slice, from row r0)
        in their texels' frames: (m, 3) float64."""
        if self.axes is None:
            return np.asarray(v, dtype=np.float64)
        return in_frame(v, [a[q] for a in self.axes])

    def pixels(self, r, c):
        """Flat pixel indices (from row r0) of image rows r, columns c (None: no frames)."""
        return None if self.axes is None else (np.asarray(r) - self.r0) * self.width + c

    def normals_rows(self, rows):
        """The unit normals (geometry.unit_normals, made once) of the image rows `rows`."""
        if self.n is None:
            return None
        if self.unit is None:
            from .geometry import unit_normals
            self.unit = unit_normals(self.n)
        w = self.n.shape[1]
        return self.unit[(rows.start - self.r0) * w:(rows.stop - self.r0) * w]


def _check_frames(capture, normals):
    if normals is None and not capture.planar:
        raise ISTError(f"{capture.path}: the sample is not planar; grid mode needs per-texel "
                       "normals (Section 5)")


def _observe_rows(capture, entry, rgb, valid, rows, normals):
    from .geometry import observe
    return observe(capture, entry, rgb, valid, rows=rows,
                   normals=None if normals is None else normals.normals_rows(rows), unit=True)


def _denominator(capture, entry):
    """Observations mode: E cos(theta_i) (3, 1) float32 of one image, the same for every
    texel (one row of observe gives it; no pixel enters it), or None when its light or
    camera is below the horizon (then V = 0 and C = 0 in its columns)."""
    row = np.zeros((1, capture.width, 3), np.float32)
    o = _observe_rows(capture, entry, row, np.ones(row.shape, bool), slice(0, 1), None)
    if not (o.cos_i[0] > 0 and o.cos_o[0] > 0):
        return None
    return (o.E[0] * o.cos_i[0]).astype(np.float32)[:, None]        # as observe does


# ---------------------------------------------------------------- one pass, block by block
#
# The pass over the images is split into blocks of capture rows (blocks.row_blocks): the
# task of a block reads only its rows of each image it needs and returns its texels' part
# of the matrices; the parts are placed by texel. Every texel's values come from the same
# elementwise arithmetic, in image order, whatever the blocks or the runner.

@dataclass
class _Pass:
    """What every block's task shares (sent once to each worker)."""

    capture: Capture
    mode: str                      # 'observations' | 'grid'
    cols: Optional[np.ndarray]     # images / grid cells of matrix A; None: every grid cell
    denoms: Optional[list] = None  # observations: _denominator of each image
    grid: Optional[object] = None
    sigma: float = 0.5
    w_full: float = 1.0
    pre: Optional[np.ndarray] = None      # grid: centre_preweight of the cells `cols`
    horizon: Optional[np.ndarray] = None  # grid: horizon_ok of the cells `cols`


@dataclass
class _Job:
    """One block's share: its rows, the texels of A and B in it (A None: every mask texel
    of its rows), and its rows of the texel frames (grid mode)."""

    block: RowBlock
    texA: Optional[np.ndarray]
    texB: np.ndarray
    normals: Optional[np.ndarray] = None
    tangents: Optional[np.ndarray] = None


class _ImageColumns:
    """Observations mode: V, C of a block's texels over n_cols image columns, image by
    image, column-major (m, n): one contiguous row per column, cheap writes per image."""

    def __init__(self, capture, tex, lo, hi, n_cols):
        W = capture.width
        flat = (tex[:, 0].astype(np.int64) - lo) * W + tex[:, 1]
        whole = len(flat) == (hi - lo) * W and np.array_equal(flat, np.arange(len(flat)))
        self.flat = None if whole else flat
        mask = capture.mask[tex[:, 0], tex[:, 1]]
        self.inmask, self.all_in = mask[:, None], bool(mask.all())
        self.V = np.zeros((3 * n_cols, len(tex)), np.float32)
        self.C = np.zeros((3 * n_cols, len(tex)), bool)

    def put(self, j, rgbf, valf, denom):
        """Column j from one image: V = pixel / (E cos theta_i), C = valid and in the mask."""
        sl = slice(3 * j, 3 * j + 3)
        px = rgbf if self.flat is None else rgbf[self.flat]
        ok = valf if self.flat is None else valf[self.flat]
        if not self.all_in:
            ok = ok & self.inmask
        vb = self.V[sl]
        np.divide(px.T, denom, out=vb)
        self.C[sl] = ok.T
        if not ok.all():
            vb[~ok.T] = 0


def _block_texels(capture, job):
    """(texels of A, texels of B, first row, end row) of a block: the rows they span."""
    b = job.block
    if job.texA is None:
        r, c = np.nonzero(capture.mask[b.r0:b.r1])
        texA = np.stack([r + b.r0, c], axis=1).astype(np.int32)
    else:
        texA = job.texA
    rows = np.concatenate([texA[:, 0], job.texB[:, 0]])
    if len(rows) == 0:
        return texA, job.texB, b.r0, b.r0
    return texA, job.texB, int(rows.min()), int(rows.max()) + 1


def _observation_block(job, p):
    """Observations mode, one block: (A, B) column-major (V, C) parts of its texels (B
    None when the block holds no full-row texel). Reads rows of the images A needs, and
    of every image when B does."""
    from .capture import read_image
    cap = p.capture
    texA, texB, lo, hi = _block_texels(cap, job)
    A = _ImageColumns(cap, texA, lo, hi, len(p.cols))
    B = _ImageColumns(cap, texB, lo, hi, cap.n_images) if len(texB) else None
    pos = -np.ones(cap.n_images, dtype=np.int64)
    pos[p.cols] = np.arange(len(p.cols))
    for k, entry in enumerate(cap.entries):
        if hi == lo or (pos[k] < 0 and B is None):
            continue
        rgb, valid = read_image(cap, entry, rows=(lo, hi))
        denom = p.denoms[k]
        if denom is not None:
            rgbf, valf = rgb.reshape(-1, 3), valid.reshape(-1, 3)
            if pos[k] >= 0:
                A.put(pos[k], rgbf, valf, denom)
            if B is not None:
                B.put(k, rgbf, valf, denom)
    return (A.V, A.C), None if B is None else (B.V, B.C)


def _grid_angles(grid):
    """(n_cells, 3) (theta_h, theta_d, folded phi_d) of every cell centre."""
    if grid.kind == "isotropic":
        return np.stack(grid.centres(), axis=1)
    a = to_rusink(*grid.centre_dirs())
    return np.stack([a[0], a[2], fold_phi_d(a[3])], axis=1)


class _RawSamples:
    """The raw samples of a few texels, for their full grid rows (n_images x 12 floats per
    texel: wi, wo in the texel frame, f_r and conf), resampled by push-pull at the end."""

    def __init__(self, tex, n_img):
        self.tex = tex
        self.wi, self.wo, self.f, self.c = (np.zeros((n_img, len(tex), 3), np.float32)
                                            for _ in range(4))

    def add_block(self, k, o, rs, width, frames):
        """Image k from its observation `o` over the image rows rs (a slice)."""
        t = self.tex
        sel = np.nonzero((t[:, 0] >= rs.start) & (t[:, 0] < rs.stop))[0]
        if len(sel):
            tr, tc = t[sel, 0], t[sel, 1]
            q = (tr - rs.start) * width + tc
            p = frames.pixels(tr, tc)
            self.wi[k, sel] = frames.local(o.wi[q], p)
            self.wo[k, sel] = frames.local(o.wo[q], p)
            self.f[k, sel] = o.f_r[q]
            self.c[k, sel] = o.conf[q]

    @property
    def arrays(self):
        return self.wi, self.wo, self.f, self.c

    def place(self, sel, arrays):
        """A block's samples (its `arrays`) at the texels `sel`."""
        for mine, part in zip(self.arrays, arrays):
            mine[:, sel] = part

    def matrix(self, grid, angles, dw, info, chunk=8):
        """Every grid cell for every texel by the full push-pull (pushpull.resample)."""
        n, n_img = len(self.tex), self.wi.shape[0]
        V = np.zeros((n, 3 * grid.n_cells), np.float32)
        C = np.zeros_like(V)
        for s in range(0, n, chunk):
            e = min(n, s + chunk)
            wi, wo, f, c = (a[:, s:e].transpose(1, 0, 2).reshape(-1, 3)
                            for a in (self.wi, self.wo, self.f, self.c))
            v, cf = resample(grid, wi, wo, f, c, tex=np.repeat(np.arange(e - s), n_img),
                             n_tex=e - s, sigma=info["sigma"], w_full=info["w_full"],
                             order=info["order"])
            V[s:e] = v.reshape(e - s, -1)
            C[s:e] = cf.reshape(e - s, -1)
        return ReflectanceMatrix(V, C, self.tex, np.arange(grid.n_cells, dtype=np.int64), "grid",
                                 angles, grid=grid, dw=dw, info=dict(info))


class _SelectedCells:
    """A block's texels over selected grid cells, splatted image by image (order 0, no
    pull: the cells are chosen where the data are dense, see select_cells)."""

    def __init__(self, p, tex, lo, hi, width):
        self.grid, self.sigma = p.grid, p.sigma
        self.lut = -np.ones(p.grid.n_cells, dtype=np.int64)
        self.lut[p.cols] = np.arange(len(p.cols))
        self.taps = KeptTaps(self.lut, p.grid.shape, p.grid.periodic)
        self.W = np.zeros((len(tex), len(p.cols), 3), np.float32)
        self.WV = np.zeros_like(self.W)
        index = -np.ones((hi - lo, width), dtype=np.int64)
        index[tex[:, 0] - lo, tex[:, 1]] = np.arange(len(tex))
        self.index, self.width = index.reshape(-1), width
        self.inside = self.index >= 0

    def add_block(self, o, rs, frames):
        """Splat the observation `o` of the image rows rs: g = f_r cos^2(theta_d) (step 0)."""
        c = o.conf
        idx = np.nonzero(self.inside & ((c[:, 0] > 0) | (c[:, 1] > 0) | (c[:, 2] > 0)))[0]
        if len(idx) == 0:
            return
        first = (rs.start - frames.r0) * self.width           # pixel 0 of o in the frames
        if len(idx) == o.n:                # every pixel: slices, no gathers
            q = slice(first, first + o.n)
            wi, wo, f, rows = frames.local(o.wi, q), frames.local(o.wo, q), o.f_r, self.index
        else:
            wi, wo = frames.local(o.wi[idx], idx + first), frames.local(o.wo[idx], idx + first)
            f, c, rows = o.f_r[idx], c[idx], self.index[idx]
        g = self.grid
        splat_into(self.W, self.WV, g.coords(wi, wo), f, c, g.shape, g.periodic, self.lut, rows,
                   sigma=self.sigma, pre=preweight(wi, wo).astype(np.float32), taps=self.taps)

    def finish(self, p):
        """(V, C) (texels, 3 n_cols): V = WV / W / cos^2(theta_d) of the cell centre;
        C = min(W / w_full, 1), 0 below the horizon."""
        W, WV, self.W, self.WV = self.W, self.WV, None, None
        n = len(W)
        V = np.divide(WV, W, out=np.zeros_like(WV), where=W > 0)
        V /= p.pre[None, :, None]
        del WV
        C = np.minimum(W / np.float32(p.w_full), 1.0)
        del W
        C *= p.horizon[None, :, None]
        return V.reshape(n, -1), C.reshape(n, -1)


def _grid_block(job, p):
    """Grid mode, one block: (A, B) of its texels: A the (V, C) rows over the cells
    p.cols, or raw samples (p.cols None: every cell, by push-pull later); B the raw
    samples of its full-row texels (None without any)."""
    from .capture import read_image
    cap = p.capture
    texA, texB, lo, hi = _block_texels(cap, job)
    frames = _Frames(job.normals, job.tangents, job.block.r0)
    n_img, W = cap.n_images, cap.width
    sub = None if p.cols is None else _SelectedCells(p, texA, lo, hi, W)
    rawA = _RawSamples(texA, n_img) if sub is None else None
    rawB = _RawSamples(texB, n_img) if len(texB) else None
    rs = slice(lo, hi)
    for k, entry in enumerate(cap.entries if hi > lo else ()):
        rgb, valid = read_image(cap, entry, rows=(lo, hi))
        o = _observe_rows(cap, entry, rgb, valid, rs, frames)
        for R in (rawA, rawB):
            if R is not None:
                R.add_block(k, o, rs, W, frames)
        if sub is not None:
            sub.add_block(o, rs, frames)
    A = rawA.arrays if sub is None else sub.finish(p)
    return A, None if rawB is None else rawB.arrays


def _jobs(capture, texA, texB, normals, tangents, texels_per_block):
    """The blocks' jobs, and where each block's texels of A and B go (index arrays)."""
    H = capture.height
    blocks = row_blocks(capture.mask, texels_per_block) or [RowBlock(0, H, 0)]
    of_row = np.repeat(np.arange(len(blocks)), [b.r1 - b.r0 for b in blocks])
    inB = of_row[texB[:, 0]] if texB is not None else np.zeros(0, np.int64)
    inA = None if texA is None else of_row[texA[:, 0]]
    jobs, posA, posB, start = [], [], [], 0
    for j, b in enumerate(blocks):
        if inA is None:                              # every mask texel, row-major
            pa = np.arange(start, start + b.n_texels)
            start += b.n_texels
        else:
            pa = np.nonzero(inA == j)[0]
        pb = np.nonzero(inB == j)[0]
        rows = slice(b.r0, b.r1)
        jobs.append(_Job(b, None if inA is None else texA[pa],
                         texB[pb] if texB is not None else np.zeros((0, 2), np.int32),
                         None if normals is None else normals[rows],
                         None if tangents is None else tangents[rows]))
        posA.append(pa)
        posB.append(pb)
    return jobs, posA, posB


def _place_columns(out, pos, part):
    """out[pos] = part.T: a column-major (m, n) block into rows `pos`, in cache-sized tiles
    (a slice when pos is a run of rows: no fancy-index copy)."""
    n = part.shape[1]
    run = n > 0 and int(pos[-1]) - int(pos[0]) == n - 1 and bool(np.all(np.diff(pos) == 1))
    for s in range(0, n, 256):
        e = min(n, s + 256)
        rows = slice(int(pos[0]) + s, int(pos[0]) + e) if run else pos[s:e]
        out[rows] = part[:, s:e].T


def _one_pass(p, texA, texB, normals, tangents, runner, progress, texels_per_block, n_A):
    """The pass over the images on `runner`, block by block: (A parts, B parts) placed.
    Observations: ((VA, CA), (VB, CB)); grid: ((VA, CA) or raw A, raw B); B None if
    texB is None. n_A: the rows of A (texA None: every mask texel)."""
    cap = p.capture
    jobs, posA, posB = _jobs(cap, texA, texB, normals, tangents, texels_per_block)
    fn = _observation_block if p.mode == "observations" else _grid_block
    n_img = cap.n_images
    if p.mode == "observations" or p.cols is not None:
        m = 3 * len(p.cols)
        A = (np.empty((n_A, m), np.float32), np.empty((n_A, m), np.float32))
    else:
        A = _RawSamples(texA if texA is not None else _texels(cap, None), n_img)
    if texB is None:
        B = None
    elif p.mode == "observations":
        B = (np.zeros((len(texB), 3 * n_img), np.float32), np.zeros((len(texB), 3 * n_img), np.float32))
    else:
        B = _RawSamples(texB, n_img)
    for i, (a, b) in (runner or InProcess()).imap(fn, jobs, p, progress=progress):
        if p.mode == "observations":
            for out, part in zip(A, a):
                _place_columns(out, posA[i], part)
            for out, part in zip(B or (), b or ()):
                _place_columns(out, posB[i], part)
        else:
            if isinstance(A, _RawSamples):
                A.place(posA[i], a)
            else:
                A[0][posA[i]], A[1][posA[i]] = a
            if b is not None:
                B.place(posB[i], b)
    return A, B


def _stream_observations(capture, cols, texA, texB, progress, runner, texels_per_block):
    """Observations mode, one pass over the images: A = texA x images `cols`, B = texB x
    every image (None if texB is None). texA None: every mask texel."""
    n_img = capture.n_images
    p = _Pass(capture, "observations", np.asarray(cols, np.int64),
              denoms=[_denominator(capture, e) for e in capture.entries])
    tA = _texels(capture, None) if texA is None else texA
    (VA, CA), VB = _one_pass(p, texA, texB, None, None, runner, progress, texels_per_block, len(tA))
    ang = observation_angles(capture)
    A = ReflectanceMatrix(VA, CA, tA, p.cols, "observations", ang[p.cols], info={"n_images": n_img})
    B = None
    if texB is not None:
        B = ReflectanceMatrix(*VB, texB, np.arange(n_img, dtype=np.int64), "observations", ang,
                              info={"n_images": n_img})
    return A, B


def _stream_grid(capture, grid, cols, texA, texB, progress, sigma, w_full, order, normals,
                 tangents, runner, texels_per_block):
    """Grid mode, one pass over the images: A = texA x grid cells `cols` (None: every cell,
    by the full push-pull), B = texB x every cell (None if texB is None)."""
    _check_frames(capture, normals)
    normals = None if normals is None else np.asarray(normals, np.float64)
    tangents = None if tangents is None else np.asarray(tangents, np.float64)
    c = None if cols is None else np.asarray(cols, np.int64)
    p = _Pass(capture, "grid", c, grid=grid, sigma=sigma, w_full=w_full,
              pre=None if c is None else centre_preweight(grid).astype(np.float32)[c],
              horizon=None if c is None else horizon_ok(grid)[c])
    tA = _texels(capture, None) if texA is None else texA
    A, B = _one_pass(p, texA, texB, normals, tangents, runner, progress, texels_per_block, len(tA))
    angles, dw = _grid_angles(grid), grid.dw()
    info = {"n_images": capture.n_images, "sigma": sigma, "w_full": w_full, "order": order}
    if c is None:
        A = A.matrix(grid, angles, dw, info)
    else:
        A = ReflectanceMatrix(A[0], A[1], tA, c, "grid", angles[c], grid=grid, dw=dw[c],
                              info=dict(info, order=0))
    B = B.matrix(grid, angles, dw, info) if texB is not None else None
    return A, B


def raw_samples(capture, grid, normals, tangents, progress=None, runner=None,
                texels_per_block=DEFAULT_TEXELS_PER_BLOCK):
    """Every mask texel's raw samples in its own frame from one pass over the images,
    block by block on `runner` (Section 5's frames; for pooled.py): a _RawSamples whose
    texels are the mask's, row-major, and whose wi, wo (texel frame), f_r and conf are
    (n_images, n, 3) float32."""
    _check_frames(capture, normals)
    p = _Pass(capture, "grid", None, grid=grid)
    as64 = (lambda a: None if a is None else np.asarray(a, np.float64))
    n = int(np.count_nonzero(capture.mask))
    return _one_pass(p, None, None, as64(normals), as64(tangents), runner, progress,
                     texels_per_block, n)[0]


def _grid_of(grid):
    """IsoGrid() for None, make_grid for a name, else the grid itself."""
    return IsoGrid() if grid is None else (make_grid(grid) if isinstance(grid, str) else grid)


def _columns(columns, n, what, select):
    """Column indices from build_matrix's `columns`: None (all n), 'subsample' (select())
    or indices checked against 0..n-1."""
    if columns is None:
        return np.arange(n)
    if isinstance(columns, str):
        if columns != "subsample":
            raise ISTError(f"columns must be None, 'subsample' or indices, got {columns!r}")
        return select()
    cols = np.asarray(columns, dtype=np.int64)
    if len(cols) and (cols.min() < 0 or cols.max() >= n):
        raise ISTError(f"columns: {what} index outside 0..{n - 1}")
    return cols


def build_matrix(capture, mode="auto", grid=None, columns=None, rows=None, progress=None,
                 n_columns=50, sigma=0.5, w_full=1.0, order=1, normals=None, tangents=None,
                 max_bytes=DEFAULT_MAX_BYTES, runner=None,
                 texels_per_block=DEFAULT_TEXELS_PER_BLOCK):
    """Build the reflectance matrix of a capture by streaming its images once.

    mode: 'auto' (observations when capture.all_distant and capture.planar, else grid),
    'observations' or 'grid'.  grid: IsoGrid (default) / AnisoGrid / 'isotropic' /
    'anisotropic' (grid mode only).  columns: None (every image / every grid cell),
    'subsample' (~n_columns spread cells, Section 4.4.2) or an array of image / cell
    indices (each gives 3 columns, one per channel).  rows: None (every mask texel),
    flat texel indices or (n, 2) (row, col).  progress: callback(done, total) per block.
    sigma, w_full, order: push-pull kernel (pushpull.py).  normals, tangents: optional
    (H, W, 3) per-texel frames for grid mode.  Refuses (ISTError) if V and C would
    exceed max_bytes: grid mode over all texels needs columns='subsample'.
    runner: a blocks runner (default in process); texels_per_block: the blocks' size
    (blocks.row_blocks). Neither changes any value.
    """
    mode = _resolve_mode(capture, mode)
    texA = None if rows is None else _texels(capture, rows)
    n_A = int(np.count_nonzero(capture.mask)) if texA is None else len(texA)
    run = (runner, texels_per_block)
    if mode == "observations":
        cols = _columns(columns, capture.n_images, "image",
                        lambda: select_observations(capture, n_columns))
        _check_size(n_A, 3 * len(cols), max_bytes, str(capture.path))
        return _stream_observations(capture, cols, texA, None, progress, *run)[0]
    g = _grid_of(grid)
    _check_frames(capture, normals)
    cols = None if columns is None else _columns(
        columns, g.n_cells, "cell", lambda: select_cells(capture, g, n_columns, sigma, w_full))
    _check_size(n_A, 3 * (g.n_cells if cols is None else len(cols)), max_bytes,
                str(capture.path))
    return _stream_grid(capture, g, cols, texA, None, progress, sigma, w_full, order, normals,
                        tangents, *run)[0]


def subsample(capture: Capture, n_columns: int = 50, n_rows: int = 100, seed: int = 0,
              mode: str = "auto", grid: Grid | str | None = None,
              progress: Optional[Progress] = None, sigma: float = 0.5, w_full: float = 1.0,
              order: int = 1, normals: Optional[np.ndarray] = None,
              tangents: Optional[np.ndarray] = None,
              max_bytes: int = DEFAULT_MAX_BYTES, runner: Optional[Any] = None,
              texels_per_block: int = DEFAULT_TEXELS_PER_BLOCK,
              ) -> tuple[ReflectanceMatrix, ReflectanceMatrix]:
    """Section 4.4.2 in one pass over the images: returns (sub, full).

    sub: every mask texel x ~n_columns selected cells/observations (x 3 channels);
    full: n_rows random mask texels (numpy Generator(seed)) x every column.
    The pass runs block by block on `runner` (blocks.py; default in process): each
    block's task reads only its image rows. progress(done, total) per block.
    """
    mode = _resolve_mode(capture, mode)
    n_A = int(np.count_nonzero(capture.mask))
    texB = random_texels(capture, n_rows, seed)
    run = (runner, texels_per_block)
    if mode == "observations":
        cols = select_observations(capture, n_columns)
        _check_size(n_A, 3 * len(cols), max_bytes, str(capture.path))
        return _stream_observations(capture, cols, None, texB, progress, *run)
    g = _grid_of(grid)
    _check_frames(capture, normals)
    cols = select_cells(capture, g, n_columns, sigma=sigma, w_full=w_full)
    _check_size(n_A, 3 * len(cols), max_bytes, str(capture.path))
    _check_size(len(texB), 3 * g.n_cells, max_bytes, f"{capture.path}: full grid rows",
                hint="pass a smaller n_rows or a larger max_bytes")
    return _stream_grid(capture, g, cols, None, texB, progress, sigma, w_full, order, normals,
                        tangents, *run)
