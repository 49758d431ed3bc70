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

**Streaming and memory.**  Images are read one at a time (capture.read_image ->
geometry.observe); apart from one image only output-sized accumulators are kept.  A
full grid for every texel (45,000 cells x 3 x 262,144 texels = 141 GB for the paper's
isotropic grid) cannot be held, so in grid mode with all texels only *subsampled*
columns are kept; they are accumulated directly (order-0 Gaussian splat into the
selected cells: weight and weighted value, the size of the output); the pull step is
not needed there because the columns are chosen where the data are dense (mean
confidence >= 0.5 over a 3 x 3 set of probe texels, see select_cells); cells that a
texel does not observe keep C = 0 (missing data for the confidence-weighted ACLS).  Full grid rows (every cell) are built for a limited set of
texels (the ~100 random rows of Section 4.4.2) from their gathered raw samples,
n_images x 12 floats per texel, by the full push-pull.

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
from typing import Optional

import numpy as np

from .errors import ISTError
from .grid import IsoGrid, make_grid, rusink_features
from .pushpull import centre_preweight, horizon_ok, preweight, resample
from .rusink import fold_phi_d, to_frame, to_rusink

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


def _centre_dirs(capture):
    """(wi, wo) (n_images, 3) toward each emitter from the centre of the sample."""
    from .geometry import directions
    z = np.zeros((1, 3))
    wi = np.array([directions(e.light, z)[0][0] for e in capture.entries])
    wo = np.array([directions(e.view, z)[0][0] for e in capture.entries])
    return wi, wo


def select_observations(capture, n_columns=50):
    """Indices of ~n_columns images spread over (theta_h, theta_d, phi_d) (Section 4.4.2)."""
    wi, wo = _centre_dirs(capture)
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
    from .pushpull import splat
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
    """Per-texel local frames for grid mode (planar: the sample frame)."""

    def __init__(self, capture, normals, tangents):
        self.n = None if normals is None else np.asarray(normals, dtype=np.float64)
        self.t = None if tangents is None else np.asarray(tangents, dtype=np.float64)
        if self.n is None and not capture.planar:
            raise ISTError(f"{capture.path}: the sample is not planar; grid mode needs per-texel "
                           "normals (Section 5)")

    def local(self, v, r, c):
        if self.n is None and self.t is None:
            return np.asarray(v, dtype=np.float64)
        n = np.array([0.0, 0.0, 1.0]) if self.n is None else self.n[r, c]
        if self.t is None:
            t = np.where(np.abs(n[..., :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        else:
            t = self.t[r, c]
        return to_frame(np.asarray(v, dtype=np.float64), n, t)

    def normals_rows(self, rows):
        return None if self.n is None else self.n[rows].reshape(-1, 3)


class _blocks:
    """A column-major (m, n) accumulator kept as texel blocks of (m, <=block) arrays.

    Writing one column (one image channel) is then contiguous; `finish` builds the
    C-contiguous (n, m) matrix, freeing each block once copied, so the peak stays about
    one output array plus one block.
    """

    def __init__(self, m, n, dtype, block=16384):
        self.m, self.n = m, n
        self.ranges = [(b, min(n, b + block)) for b in range(0, n, block)]
        self.arrays = [np.zeros((m, b1 - b0), dtype) for b0, b1 in self.ranges]

    def finish(self, dtype):
        out = np.empty((self.n, self.m), dtype)
        for i, (b0, b1) in enumerate(self.ranges):
            a = self.arrays[i]
            for s in range(0, b1 - b0, 256):           # cache-sized transposition tiles
                e = min(b1 - b0, s + 256)
                out[b0 + s:b0 + e] = a[:, s:e].T
            self.arrays[i] = a = None
        return out


def _observe_rows(capture, entry, rgb, valid, rows, normals):
    from .geometry import observe
    return observe(capture, entry, rgb, valid, rows=rows,
                   normals=None if normals is None else normals.normals_rows(rows))


def _stream(capture, mode, grid, colsA, texA, texB, progress, sigma, w_full, order,
            frames, block_texels=1 << 16):
    """One pass over the images.  Returns (A, B) ReflectanceMatrix (B None if texB None)."""
    from .capture import read_image
    n_img = capture.n_images
    H, W = capture.height, capture.width
    nA = len(texA)
    outB = texB is not None
    if mode == "observations":
        posA = -np.ones(n_img, dtype=np.int64)
        posA[colsA] = np.arange(len(colsA))
        # accumulated column-major (one contiguous row per column: cheap writes per image)
        # in texel blocks, transposed to (texels, columns) C order at the end, freeing
        # each block as it goes (peak ~ the output)
        VA, CA = _blocks(3 * len(colsA), nA, np.float32), _blocks(3 * len(colsA), nA, bool)
        if outB:
            VB, CB = _blocks(3 * n_img, len(texB), np.float32), _blocks(3 * n_img, len(texB), bool)
        mask_f = capture.mask.reshape(-1)
        targets = []
        for tex, V, C in ((texA, VA, CA), (texB, VB, CB) if outB else (None, None, None)):
            if tex is None:
                continue
            flat = tex[:, 0].astype(np.int64) * W + tex[:, 1]
            whole = len(flat) == H * W and np.array_equal(flat, np.arange(H * W))
            targets.append((None if whole else flat, mask_f[flat][:, None], V, C,
                            bool(mask_f[flat].all())))
        for k, entry in enumerate(capture.entries):
            needA = posA[k] >= 0
            if not (needA or outB):
                continue
            rgb, valid = read_image(capture, entry)
            # one row of observe gives E cos(theta_i) and the horizon test, which are the
            # same for every texel in this mode; applied below to the texels needed
            o = _observe_rows(capture, entry, rgb, valid, slice(0, 1), None)
            lit = bool(o.cos_i[0] > 0 and o.cos_o[0] > 0)
            if lit:
                denom = (o.E[0] * o.cos_i[0]).astype(np.float32)[:, None]   # as observe does
                rgbf = rgb.reshape(-1, 3)
                valf = valid.reshape(-1, 3)
                for ti, (flat, inmask, V, C, all_in) in enumerate(targets):
                    if ti == 0 and not needA:
                        continue
                    j = posA[k] if ti == 0 else k
                    sl = slice(3 * j, 3 * j + 3)
                    for (b0, b1), vb, cb in zip(V.ranges, V.arrays, C.arrays):
                        px = rgbf[b0:b1] if flat is None else rgbf[flat[b0:b1]]
                        ok = valf[b0:b1] if flat is None else valf[flat[b0:b1]]
                        if not all_in:
                            ok = ok & inmask[b0:b1]
                        np.divide(px.T, denom, out=vb[sl])
                        cb[sl] = ok.T
                        if not ok.all():
                            vb[sl][~ok.T] = 0
            # else: light or camera below the horizon -> V = 0, C = 0 (already zero)
            if progress is not None:
                progress(k + 1, n_img)
        wi, wo = _centre_dirs(capture)
        th, _, td, pd = to_rusink(wi, wo)
        ang = np.stack([th, td, fold_phi_d(pd)], axis=1)
        del targets
        VA = VA.finish(np.float32)
        CA = CA.finish(np.float32)
        A = ReflectanceMatrix(VA, CA, texA, np.asarray(colsA, np.int64), "observations",
                              ang[colsA], info={"n_images": n_img})
        B = None
        if outB:
            VB = VB.finish(np.float32)
            CB = CB.finish(np.float32)
            B = ReflectanceMatrix(VB, CB, texB, np.arange(n_img, dtype=np.int64), "observations",
                                  ang, info={"n_images": n_img})
        return A, B

    # ---------------- grid mode
    hz = horizon_ok(grid)
    all_cols = colsA is None
    gather_A = all_cols                       # full grid for texA: gather raw samples
    if not all_cols:
        n_sel = len(colsA)
        lut = -np.ones(grid.n_cells, dtype=np.int64)
        lut[colsA] = np.arange(n_sel)
        WA = np.zeros((nA * n_sel, 3), np.float32)
        WVA = np.zeros((nA * n_sel, 3), np.float32)
        tex_index = -np.ones((H, W), dtype=np.int64)
        tex_index[texA[:, 0], texA[:, 1]] = np.arange(nA)
        blocks = []
        step = max(1, block_texels // max(1, W))
        for r0 in range(0, H, step):
            blocks.append(slice(r0, min(H, r0 + step)))
        shape = np.array(grid.shape)
        strides = np.array([int(np.prod(grid.shape[a + 1:])) for a in range(len(shape))])
        from .pushpull import _tap_offsets
        offs = _tap_offsets(len(shape), 1)
        inv2s2 = 1.0 / (2 * sigma * sigma)
    gathered = {}
    gat_tex = []
    if gather_A:
        gat_tex.append(("A", texA))
    if outB:
        gat_tex.append(("B", texB))
    for key, tex in gat_tex:
        rows_u, inv = np.unique(tex[:, 0], return_inverse=True)
        gathered[key] = dict(tex=tex, rows=rows_u, inv=inv,
                             wi=np.zeros((n_img, len(tex), 3), np.float32),
                             wo=np.zeros((n_img, len(tex), 3), np.float32),
                             f=np.zeros((n_img, len(tex), 3), np.float32),
                             c=np.zeros((n_img, len(tex), 3), np.float32))
    for k, entry in enumerate(capture.entries):
        rgb, valid = read_image(capture, entry)
        if not all_cols:
            for rs in blocks:
                o = _observe_rows(capture, entry, rgb, valid, rs, frames)
                for G in gathered.values():           # full-row texels in this block
                    sel = np.nonzero((G["tex"][:, 0] >= rs.start) & (G["tex"][:, 0] < rs.stop))[0]
                    if len(sel):
                        tr, tc = G["tex"][sel, 0], G["tex"][sel, 1]
                        q = (tr - rs.start) * W + tc
                        G["wi"][k, sel] = frames.local(o.wi[q], tr, tc)
                        G["wo"][k, sel] = frames.local(o.wo[q], tr, tc)
                        G["f"][k, sel] = o.f_r[q]
                        G["c"][k, sel] = o.conf[q]
                rr, cc = np.divmod(np.arange(o.n), W)
                rr = rr + rs.start
                ti = tex_index[rr, cc]
                keep = (ti >= 0) & np.any(o.conf > 0, axis=1)
                if not keep.any():
                    continue
                idx = np.nonzero(keep)[0]
                wi = frames.local(o.wi[idx], rr[idx], cc[idx])
                wo = frames.local(o.wo[idx], rr[idx], cc[idx])
                x = grid.coords(wi, wo)
                pw = preweight(wi, wo).astype(np.float32)      # g = f_r cos^2(theta_d)
                base = np.rint(x).astype(np.int64)
                for off in offs:
                    kk = base + off
                    ok = np.ones(len(kk), bool)
                    for a in range(len(shape)):
                        if grid.periodic[a]:
                            kk[:, a] %= shape[a]
                        else:
                            ok &= (kk[:, a] >= 0) & (kk[:, a] < shape[a])
                    inside = np.nonzero(ok)[0]
                    s_in = lut[kk[inside] @ strides]
                    hit = inside[s_in >= 0]
                    if len(hit) == 0:
                        continue
                    g = np.exp(-np.sum((kk[hit] - x[hit]) ** 2, axis=1) * inv2s2)
                    tgt = ti[idx[hit]] * n_sel + s_in[s_in >= 0]
                    wgt = (g[:, None] * o.conf[idx[hit]]).astype(np.float32)
                    np.add.at(WA, tgt, wgt)
                    np.add.at(WVA, tgt, wgt * o.f_r[idx[hit]] * pw[hit, None])
        for key, G in (gathered.items() if all_cols else ()):
            for ri, r in enumerate(G["rows"]):
                sel = np.nonzero(G["inv"] == ri)[0]
                o = _observe_rows(capture, entry, rgb, valid, slice(int(r), int(r) + 1), frames)
                cc = G["tex"][sel, 1]
                G["wi"][k, sel] = frames.local(o.wi[cc], np.full(len(cc), r), cc)
                G["wo"][k, sel] = frames.local(o.wo[cc], np.full(len(cc), r), cc)
                G["f"][k, sel] = o.f_r[cc]
                G["c"][k, sel] = o.conf[cc]
        if progress is not None:
            progress(k + 1, n_img)

    th, td, pd = grid.centres() if grid.kind == "isotropic" else (None, None, None)
    if grid.kind == "isotropic":
        angles_all = np.stack([th, td, pd], axis=1)
    else:
        wi_c, wo_c = grid.centre_dirs()
        a = to_rusink(wi_c, wo_c)
        angles_all = np.stack([a[0], a[2], fold_phi_d(a[3])], axis=1)
    dw_all = grid.dw()

    def full_rows(G, tex, chunk=8):
        n = len(tex)
        V = np.zeros((n, 3 * grid.n_cells), np.float32)
        C = np.zeros_like(V)
        for s in range(0, n, chunk):
            e = min(n, s + chunk)
            m = e - s
            wi = G["wi"][:, s:e].transpose(1, 0, 2).reshape(-1, 3)
            wo = G["wo"][:, s:e].transpose(1, 0, 2).reshape(-1, 3)
            f = G["f"][:, s:e].transpose(1, 0, 2).reshape(-1, 3)
            c = G["c"][:, s:e].transpose(1, 0, 2).reshape(-1, 3)
            t = np.repeat(np.arange(m), n_img)
            v, cf = resample(grid, wi, wo, f, c, tex=t, n_tex=m, sigma=sigma, w_full=w_full,
                             order=order)
            V[s:e] = v.reshape(m, -1)
            C[s:e] = cf.reshape(m, -1)
        cells = np.arange(grid.n_cells, dtype=np.int64)
        return ReflectanceMatrix(V, C, tex, cells, "grid", angles_all, grid=grid, dw=dw_all,
                                 info={"n_images": n_img, "sigma": sigma, "w_full": w_full,
                                       "order": order})

    if all_cols:
        A = full_rows(gathered["A"], texA)
    else:
        WA = WA.reshape(nA, n_sel, 3)
        WVA = WVA.reshape(nA, n_sel, 3)
        VA = np.divide(WVA, WA, out=np.zeros_like(WVA), where=WA > 0)
        VA /= centre_preweight(grid).astype(np.float32)[colsA][None, :, None]
        del WVA
        CA = np.minimum(WA / np.float32(w_full), 1.0)
        del WA
        CA *= hz[colsA][None, :, None]
        A = ReflectanceMatrix(VA.reshape(nA, -1), CA.reshape(nA, -1).astype(np.float32), texA,
                              np.asarray(colsA, np.int64), "grid", angles_all[colsA], grid=grid,
                              dw=dw_all[colsA],
                              info={"n_images": n_img, "sigma": sigma, "w_full": w_full,
                                    "order": 0})
    B = full_rows(gathered["B"], texB) if outB else None
    return A, B


def build_matrix(capture, mode="auto", grid=None, columns=None, rows=None, progress=None,
                 n_columns=50, sigma=0.5, w_full=1.0, order=1, normals=None, tangents=None,
                 max_bytes=DEFAULT_MAX_BYTES):
    """Build the reflectance matrix of a capture by streaming its images once.

    mode: 'auto' (observations when capture.all_distant and capture.planar, else grid),
    'observations' or 'grid'.  grid: IsoGrid (default) / AnisoGrid / 'isotropic' /
    'anisotropic' (grid mode only).  columns: None (every image / every grid cell),
    'subsample' (~n_columns spread cells, Section 4.4.2) or an array of image / cell
    indices (each gives 3 columns, one per channel).  rows: None (every mask texel),
    flat texel indices or (n, 2) (row, col).  progress: callback(done, total).
    sigma, w_full, order: push-pull kernel (pushpull.py).  normals, tangents: optional
    (H, W, 3) per-texel frames for grid mode.  Refuses (ISTError) if V and C would
    exceed max_bytes: grid mode over all texels needs columns='subsample'.
    """
    mode = _resolve_mode(capture, mode)
    texA = _texels(capture, rows)
    if mode == "observations":
        if columns is None:
            cols = np.arange(capture.n_images)
        elif isinstance(columns, str):
            if columns != "subsample":
                raise ISTError(f"columns must be None, 'subsample' or indices, got {columns!r}")
            cols = select_observations(capture, n_columns)
        else:
            cols = np.asarray(columns, dtype=np.int64)
            if len(cols) and (cols.min() < 0 or cols.max() >= capture.n_images):
                raise ISTError(f"columns: image index outside 0..{capture.n_images - 1}")
        _check_size(len(texA), 3 * len(cols), max_bytes, str(capture.path))
        A, _ = _stream(capture, mode, None, cols, texA, None, progress, sigma, w_full, order, None)
        return A
    g = IsoGrid() if grid is None else (make_grid(grid) if isinstance(grid, str) else grid)
    frames = _Frames(capture, normals, tangents)
    if columns is None:
        cols = None
        _check_size(len(texA), 3 * g.n_cells, max_bytes, str(capture.path))
    elif isinstance(columns, str):
        if columns != "subsample":
            raise ISTError(f"columns must be None, 'subsample' or indices, got {columns!r}")
        cols = select_cells(capture, g, n_columns, sigma=sigma, w_full=w_full)
    else:
        cols = np.asarray(columns, dtype=np.int64)
        if len(cols) and (cols.min() < 0 or cols.max() >= g.n_cells):
            raise ISTError(f"columns: cell index outside 0..{g.n_cells - 1}")
    if cols is not None:
        _check_size(len(texA), 3 * len(cols), max_bytes, str(capture.path))
    A, _ = _stream(capture, mode, g, cols, texA, None, progress, sigma, w_full, order, frames)
    return A


def subsample(capture, n_columns=50, n_rows=100, seed=0, mode="auto", grid=None,
              progress=None, sigma=0.5, w_full=1.0, order=1, normals=None, tangents=None,
              max_bytes=DEFAULT_MAX_BYTES):
    """Section 4.4.2 in one pass over the images: returns (sub, full).

    sub: every mask texel x ~n_columns selected cells/observations (x 3 channels);
    full: n_rows random mask texels (numpy Generator(seed)) x every column.
    """
    mode = _resolve_mode(capture, mode)
    texA = _texels(capture, None)
    texB = random_texels(capture, n_rows, seed)
    if mode == "observations":
        cols = select_observations(capture, n_columns)
        _check_size(len(texA), 3 * len(cols), max_bytes, str(capture.path))
        return _stream(capture, mode, None, cols, texA, texB, progress, sigma, w_full, order, None)
    g = IsoGrid() if grid is None else (make_grid(grid) if isinstance(grid, str) else grid)
    frames = _Frames(capture, normals, tangents)
    cols = select_cells(capture, g, n_columns, sigma=sigma, w_full=w_full)
    _check_size(len(texA), 3 * len(cols), max_bytes, str(capture.path))
    _check_size(len(texB), 3 * g.n_cells, max_bytes, f"{capture.path}: full grid rows",
                hint="pass a smaller n_rows or a larger max_bytes")
    return _stream(capture, mode, g, cols, texA, texB, progress, sigma, w_full, order, frames)
