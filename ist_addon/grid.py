"""Regular angular grids for the reflectance matrix (Lawrence et al. 2006, Section 4.4.2).

Two grids, both over Rusinkiewicz coordinates (rusink.py) with phi_d folded into
[0, pi) by reciprocity:

* `IsoGrid` (isotropic materials): theta_h x theta_d x phi_d = 100 x 30 x 15 cells by
  default.  theta_h is warped, theta_h = (pi/2) u^2 with u uniform (dense near the
  specular peak, see rusink.py); theta_d is uniform over [0, pi/2]; phi_d is uniform
  over [0, pi) and periodic.  phi_h is not represented: an isotropic BRDF does not
  depend on it.
* `AnisoGrid` (anisotropic materials): the half vector on a 64 x 64 parabolic map
  (Heidrich and Seidel 1999; p = (h_x, h_y) / (1 + h_z), the unit disk holds the upper
  hemisphere), times theta_d x phi_d = 30 x 15.

**Why phi_d is folded.**  Swapping w_i and w_o keeps w_h and turns w_d by pi about it:
(theta_d, phi_d) -> (theta_d, phi_d + pi).  A reciprocal BRDF takes the same value at
both, so phi_d and phi_d + pi are the same cell; a sample at phi_d lands in the cell of
phi_d mod pi.  With this parameterization the tabulated BRDF is reciprocal by
construction (Section 4.3.1).

**Continuous cell coordinates.**  `coords(wi, wo)` returns, per axis, the fractional
cell index with cell *centres at integers* (cell k spans [k - 0.5, k + 0.5)); the
periodic axis (phi_d) wraps, the others are clamped by the splatter (pushpull.py).

**Solid-angle weights dw** (needed for energy conservation, Section 4.3.1).  A cell c
is a set of (w_i, w_o) pairs; we define

    dw_c = (1/pi) * integral over c of cos(theta_i) cos(theta_o) dw_i dw_o,

integrated with the Rusinkiewicz Jacobian dw_i dw_o = 4 cos(theta_d) dw_h dw_d (and
dw_h = sin(theta_h) d theta_h d phi_h, theta_h = (pi/2) u^2 so d theta_h = pi u du; for
the parabolic map dw_h = 4 / (1 + |p|^2)^2 dp_x dp_y), restricted to both directions
above the horizon, with the factor 2 of the phi_d fold and, for the isotropic grid,
the factor 2 pi of the phi_h integral.  Then for a tabulated BRDF f,
sum_c f_c dw_c = (1/pi) integral albedo(w_i) cos(theta_i) dw_i, the cosine-weighted
mean over incident directions of the directional albedo integral f cos(theta_o) dw_o.
A Lambertian f = 1/pi gives exactly 1, and any energy-conserving BRDF gives <= 1, so
`sum_c H_jc dw_c <= 1` is the (necessary, averaged) energy constraint of Section 4.3.1.
The integral is evaluated by midpoint quadrature on `sub` sub-cells per axis.

Cells whose *centre* has theta_i > pi/2 or theta_o > pi/2 are below the horizon
(`horizon_ok` False): the matrix builder gives them confidence 0 (Section 4.4.1).
"""

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .rusink import HALF_PI, fold_phi_d, from_rusink, from_rusink_cosines, to_rusink, warp_theta_h


def _mids(n, span):
    """(n,) float64: the centres of n equal cells over [0, span)."""
    return (np.arange(n) + 0.5) / n * span


class _DiffAxes:
    """What both grids share: the theta_d x phi_d axes after the half-vector ones."""

    @property
    def n_cells(self):
        return int(np.prod(self.shape))

    def _diff_coords(self, theta_d, phi_d):
        """Fractional cell coordinates along theta_d and phi_d (folded)."""
        x_d = np.asarray(theta_d) / HALF_PI * self.n_theta_d - 0.5
        x_p = fold_phi_d(phi_d) / np.pi * self.n_phi_d - 0.5
        return x_d, x_p

    def _diff_mids(self):
        """The theta_d and phi_d cell centres."""
        return _mids(self.n_theta_d, HALF_PI), _mids(self.n_phi_d, np.pi)

    def centre_dirs(self):
        """(wi, wo), each (n_cells, 3) read-only: the cell centre directions (_centre_dirs)."""
        return _cached_dirs(self)

    def horizon_ok(self):
        """(n_cells,) bool, read-only: the cells whose centre is measurable (_horizon_ok)."""
        return _cached_horizon(self)


@dataclass(frozen=True)
class IsoGrid(_DiffAxes):
    """Isotropic grid theta_h (warped) x theta_d x phi_d; defaults are the paper's."""

    n_theta_h: int = 100
    n_theta_d: int = 30
    n_phi_d: int = 15
    kind = "isotropic"

    @property
    def shape(self):
        return (self.n_theta_h, self.n_theta_d, self.n_phi_d)

    @property
    def periodic(self):
        return (False, False, True)

    def to_dict(self):
        return {"kind": self.kind, "shape": list(self.shape),
                "theta_h_warp": "theta_h = (pi/2) u^2"}

    def coords_rusink(self, theta_h, theta_d, phi_d):
        """Fractional cell coordinates (..., 3) from Rusinkiewicz angles (phi_d unfolded ok)."""
        x_h = warp_theta_h(theta_h) * self.n_theta_h - 0.5
        x_d, x_p = self._diff_coords(theta_d, phi_d)
        return np.stack([x_h, x_d, x_p], axis=-1)

    def coords(self, wi, wo):
        """Fractional cell coordinates (..., 3) of direction pairs in the local frame."""
        theta_h, _, theta_d, phi_d = to_rusink(wi, wo)
        return self.coords_rusink(theta_h, theta_d, phi_d)

    def centres(self):
        """(theta_h, theta_d, phi_d), each (n_cells,) float64, C order over `shape`."""
        u = (np.arange(self.n_theta_h) + 0.5) / self.n_theta_h
        th = HALF_PI * u * u
        td, pd = self._diff_mids()
        TH, TD, PD = np.meshgrid(th, td, pd, indexing="ij")
        return TH.ravel(), TD.ravel(), PD.ravel()

    def _centre_dirs(self):
        """The cell centre directions with phi_h = 0."""
        th, td, pd = self.centres()
        return from_rusink(th, np.zeros_like(th), td, pd)

    def _horizon_ok(self):
        """Both centre directions strictly above the horizon."""
        wi, wo = self.centre_dirs()
        return (wi[:, 2] > 0) & (wo[:, 2] > 0)

    def features(self):
        """(n_cells, 4) points for farthest-point column selection (see matrix.py)."""
        th, td, pd = self.centres()
        return rusink_features(th, td, pd)

    def dw(self, sub=4):
        """(n_cells,) float64 solid-angle weights, see the module docstring."""
        return _iso_dw(self.n_theta_h, self.n_theta_d, self.n_phi_d, sub).copy()


@lru_cache(maxsize=8)
def _iso_dw(n_h, n_d, n_p, sub):
    du, dtd, dpd = 1.0 / n_h, HALF_PI / n_d, np.pi / n_p
    u = (np.arange(n_h * sub) + 0.5) / (n_h * sub)
    td, pd = _mids(n_d * sub, HALF_PI), _mids(n_p * sub, np.pi)
    # the axes broadcast against each other (the same floats as their meshgrid)
    U, TD, PD = u[:, None, None], td[None, :, None], pd[None, None, :]
    TH = HALF_PI * U * U
    ci, co = from_rusink_cosines(TH, TD, PD)
    above = (ci > 0) & (co > 0)
    jac = 4 * np.cos(TD) * np.sin(TD) * np.sin(TH) * (np.pi * U)
    f = np.where(above, jac * ci * co, 0.0)
    f = f.reshape(n_h, sub, n_d, sub, n_p, sub).sum(axis=(1, 3, 5))
    vol = (du / sub) * (dtd / sub) * (dpd / sub)
    return (f * vol * (2 * np.pi) * 2.0 / np.pi).ravel()


@dataclass(frozen=True)
class AnisoGrid(_DiffAxes):
    """Anisotropic grid: w_h on an n_p x n_p parabolic map, times theta_d x phi_d."""

    n_p: int = 64
    n_theta_d: int = 30
    n_phi_d: int = 15
    kind = "anisotropic"

    @property
    def shape(self):
        return (self.n_p, self.n_p, self.n_theta_d, self.n_phi_d)

    @property
    def periodic(self):
        return (False, False, False, True)

    def to_dict(self):
        return {"kind": self.kind, "shape": list(self.shape),
                "half_vector_map": "parabolic p = (h_x, h_y)/(1 + h_z), p in [-1, 1]^2"}

    def coords(self, wi, wo):
        wi = np.asarray(wi, dtype=np.float64)
        wo = np.asarray(wo, dtype=np.float64)
        s = wi + wo
        h = s / np.maximum(np.linalg.norm(s, axis=-1, keepdims=True), 1e-300)
        theta_h, _, theta_d, phi_d = to_rusink(wi, wo)
        px = h[..., 0] / (1 + h[..., 2])
        py = h[..., 1] / (1 + h[..., 2])
        x0 = (px + 1) / 2 * self.n_p - 0.5
        x1 = (py + 1) / 2 * self.n_p - 0.5
        x2, x3 = self._diff_coords(theta_d, phi_d)
        return np.stack([x0, x1, x2, x3], axis=-1)

    def _axes(self):
        p = _mids(self.n_p, 2) - 1
        td, pd = self._diff_mids()
        return p, td, pd

    def centres(self):
        """(px, py, theta_d, phi_d), each (n_cells,)."""
        p, td, pd = self._axes()
        PX, PY, TD, PD = np.meshgrid(p, p, td, pd, indexing="ij")
        return PX.ravel(), PY.ravel(), TD.ravel(), PD.ravel()

    def _centre_dirs(self):
        """The cell centre directions; centres outside the unit disk get h = +z."""
        px, py, td, pd = self.centres()
        theta_h, phi_h, inside = _parabolic_to_angles(px, py)
        return from_rusink(theta_h, phi_h, td, pd)

    def _horizon_ok(self):
        """Inside the disk, both centre directions strictly above the horizon."""
        px, py, _, _ = self.centres()
        inside = px * px + py * py < 1
        wi, wo = self.centre_dirs()
        return inside & (wi[:, 2] > 0) & (wo[:, 2] > 0)

    def features(self):
        px, py, td, pd = self.centres()
        theta_h, _, _ = _parabolic_to_angles(px, py)
        return rusink_features(theta_h, td, pd)

    def dw(self, sub=2):
        return _aniso_dw(self.n_p, self.n_theta_d, self.n_phi_d, sub).copy()


# A decompose asks for the centres many times (energy, errors, levels, the fit): 1.8M cells
# on the anisotropic grid, 0.5 s each time. Computed once per grid, returned read-only.
@lru_cache(maxsize=4)
def _cached_dirs(grid):
    out = grid._centre_dirs()
    for a in out:
        a.flags.writeable = False
    return out


@lru_cache(maxsize=4)
def _cached_horizon(grid):
    ok = grid._horizon_ok()
    ok.flags.writeable = False
    return ok


def _parabolic_to_angles(px, py):
    r2 = px * px + py * py
    inside = r2 < 1
    hz = (1 - r2) / (1 + r2)
    theta_h = np.where(inside, np.arccos(np.clip(hz, -1, 1)), 0.0)
    phi_h = np.arctan2(py, px)
    return theta_h, phi_h, inside


@lru_cache(maxsize=4)
def _aniso_dw(n_p, n_d, n_pd, sub):
    dp, dtd, dpd = 2.0 / n_p, HALF_PI / n_d, np.pi / n_pd
    p = _mids(n_p * sub, 2) - 1
    td, pd = _mids(n_d * sub, HALF_PI), _mids(n_pd * sub, np.pi)
    out = np.zeros((n_p, n_p, n_d, n_pd))
    TD, PD = np.meshgrid(td, pd, indexing="ij")
    vol = (dp / sub) ** 2 * (dtd / sub) * (dpd / sub)
    for i in range(n_p * sub):           # one row of the map at a time: bounded memory
        PX = np.full((n_p * sub, 1, 1), p[i])
        PY = p[:, None, None]
        r2 = PX * PX + PY * PY
        theta_h, phi_h, inside = _parabolic_to_angles(PX, PY)
        wi, wo = from_rusink(theta_h, phi_h, TD[None], PD[None])
        ci, co = wi[..., 2], wo[..., 2]
        ok = inside & (ci > 0) & (co > 0)
        jac = 4 * np.cos(TD)[None] * np.sin(TD)[None] * 4 / (1 + r2) ** 2
        f = np.where(ok, jac * ci * co, 0.0)
        f = f.reshape(n_p, sub, n_d, sub, n_pd, sub).sum(axis=(1, 3, 5))
        out[i // sub] += f
    return (out * vol * 2.0 / np.pi).ravel()


def rusink_features(theta_h, theta_d, phi_d):
    """Embed (theta_h, theta_d, phi_d) for farthest-point selection.

    Coordinates: u = sqrt(2 theta_h / pi) (the warp, so the specular peak is spread),
    theta_d / (pi/2), and the folded phi_d on a circle of radius 1/4 (periodic, period
    pi), so all three span about one unit.
    """
    u = warp_theta_h(theta_h)
    a = 2 * np.asarray(phi_d)
    return np.stack([u, np.asarray(theta_d) / HALF_PI, 0.25 * np.cos(a), 0.25 * np.sin(a)],
                    axis=-1)


def make_grid(kind="isotropic", **kw):
    """'isotropic' | 'anisotropic' -> grid instance."""
    if kind in ("isotropic", "iso"):
        return IsoGrid(**kw)
    if kind in ("anisotropic", "aniso"):
        return AnisoGrid(**kw)
    from .errors import ISTError
    raise ISTError(f"unknown grid kind {kind!r}: expected 'isotropic' or 'anisotropic'")
