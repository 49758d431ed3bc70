"""Material transfer (Lawrence et al. 2006, Section 6): replace basis K of a tree with a
basis of another tree or with a measured isotropic BRDF (MERL binary, merl.py).

    new = transfer(tree, K, source)         source: merl_source(path) | tree_source(tree, J)

1. The new basis as an absolute f_r table on the tree's grid (grid.py): a MERL file is
   resampled at the cell centres (merl.lookup, averaged over sub-cells in theta_d and
   phi_d, where MERL is finer); a basis J of another tree (same grid, or ISTError) is its
   tabular leaf times its gain g_J (purity.py), the f_r it has at its purest texels.
2. Re-factored to 2D and 1D as decompose does (levels.brdf_terms, Section 4.3.2).
3. Energy, as the other bases (Section 4.3.1): the old basis's energy rescaling lives in
   weight map K (scores.conserve_energy moved it there), so map K is divided by g_K, the
   old basis's weight at its purest texels: there w = 1 and the new basis renders at its
   own measured value. Then conserve_energy moves any excess of the new basis into map K.
   Colour on the weights (gray bases): the basis is the channel mean and the map K takes
   the colour, the ratio of each channel's energy to the mean's.

The caller re-runs the Principled fit (pbr/) if the tree had one (transfer_cmd.py).
"""

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import merl
from .errors import ISTError
from .evaluate import centre_coords, eval_basis
from .levels import gray_leaves, brdf_terms, tabular_leaves
from .options import DecomposeOptions
from .purity import term_gains
from .scores import basis_energy, conserve_energy
from .tree import Basis, ShadeTree

SUB_D, SUB_P = 3, 6          # MERL bins per grid cell: 3 in theta_d, 12 in phi_d (default grid)

__all__ = ["Source", "merl_source", "tree_source", "transfer", "tree_grid"]


@dataclass
class Source:
    """A new basis: f_r (n_cells, 3) on the target grid, its confidence, and its name."""
    rho: np.ndarray
    conf: np.ndarray
    name: str


def tree_grid(tree: ShadeTree):
    """The grid of the tree's tabular leaves (tree.json options.grid)."""
    from .pbr.fit import tree_grid as grid_of
    return grid_of(tree)


def merl_source(path, grid) -> Source:
    """A MERL file resampled on `grid` at the cell centres (isotropic: averaged over
    SUB_D x SUB_P sub-cells of theta_d x phi_d). Unmeasured bins lower the confidence."""
    table = merl.read_merl(path)
    if grid.kind == "isotropic":
        th, td, pd = grid.centres()
        ddt, ddp = (np.pi / 2) / grid.n_theta_d, np.pi / grid.n_phi_d
        acc = np.zeros((th.size, 3))
        ok = np.zeros((th.size, 3))
        for a in range(SUB_D):
            for b in range(SUB_P):
                v = merl.lookup(table, th, td + ((a + 0.5) / SUB_D - 0.5) * ddt,
                                pd + ((b + 0.5) / SUB_P - 0.5) * ddp)
                good = np.isfinite(v)
                acc += np.where(good, v, 0.0)
                ok += good
        rho = np.divide(acc, ok, out=np.zeros_like(acc), where=ok > 0)
        conf = ok / (SUB_D * SUB_P)
    else:                       # anisotropic grid: the isotropic table at the centre pairs
        from .rusink import to_rusink
        wi, wo = grid.centre_dirs()
        th, _, td, pd = to_rusink(wi, wo)
        v = merl.lookup(table, th, td, pd)
        conf = np.isfinite(v).astype(np.float64)
        rho = np.where(conf > 0, v, 0.0)
    horizon = grid.horizon_ok()[:, None]
    return Source(np.where(horizon, np.maximum(rho, 0.0), 0.0), np.where(horizon, conf, 0.0),
                  str(path))


def tree_source(other: ShadeTree, J: int, grid, where: str) -> Source:
    """Basis J of `other` as absolute f_r on `grid`: its table times its gain g_J, every
    cell above the horizon trusted (the table is the basis, filled by push-pull where its
    capture did not measure, Section 4.4.1)."""
    if not 0 <= J < other.n_terms:
        raise ISTError(f"{where}: basis {J} is out of range (the tree has {other.n_terms} "
                       f"bases, 0..{other.n_terms - 1})")
    og = tree_grid(other)
    if (og.kind, og.shape) != (grid.kind, grid.shape):
        raise ISTError(f"{where}: its grid is {og.kind} {'x'.join(map(str, og.shape))}, the "
                       f"tree's {grid.kind} {'x'.join(map(str, grid.shape))}; a basis moves "
                       "between trees of the same grid only")
    b = other.bases[J]
    if b.tabular is not None:
        rho = np.asarray(b.tabular.values, np.float64).reshape(grid.n_cells, -1)
    else:
        rho = eval_basis(b, centre_coords(grid)).reshape(grid.n_cells, -1)
    gain = term_gains(other.weights, other.mask)[J]          # (C,)
    rho = np.broadcast_to(rho, (grid.n_cells, 3)) * np.broadcast_to(gain, 3)
    conf = np.broadcast_to(grid.horizon_ok()[:, None].astype(np.float64), rho.shape)
    return Source(np.array(rho), np.array(conf), f"{where}, basis {J}")


def _options(tree: ShadeTree) -> DecomposeOptions:
    o = tree.options or {}
    return DecomposeOptions(seed=int(o.get("seed", 0)), curves=o.get("curves", "rgb"))


def transfer(tree: ShadeTree, K: int, source: Source, where: str = "tree") -> tuple[ShadeTree, dict]:
    """A new tree with basis K replaced by `source` (module docstring), and a record of
    what was done (also appended to provenance['transfers'])."""
    if not 0 <= K < tree.n_terms:
        raise ISTError(f"{where}: basis {K} is out of range (the tree has {tree.n_terms} "
                       f"bases, 0..{tree.n_terms - 1})")
    grid = tree_grid(tree)
    if source.rho.shape != (grid.n_cells, 3):
        raise ISTError(f"{source.name}: {source.rho.shape[0]} cells, the tree's grid has "
                       f"{grid.n_cells}")
    C = tree.weights.shape[-1]
    gray = C == 3 and all(l.channels == 1 for b in tree.bases for t in b.terms for l in t.leaves) \
        and (tree.bases[K].tabular is None or tree.bases[K].tabular.channels == 1)
    rho, conf = source.rho, source.conf
    colour = np.ones(3)
    if gray:                    # colour on the weights: a gray basis, colour into map K
        e = np.einsum("c,cl->l", grid.dw() * grid.horizon_ok(), rho)
        colour = e / max(e.mean(), 1e-300) if e.mean() > 0 else np.ones(3)
        rho = np.repeat(rho.mean(axis=1, keepdims=True), 3, axis=1)
        conf = np.repeat(conf.mean(axis=1, keepdims=True), 3, axis=1)
    # 2D and 1D levels, as decompose (Section 4.3.2)
    levels = {"tabular": [Basis([], tabular=tabular_leaves(rho[None], grid, gray)[0])]}
    if tree.level != "tabular":
        t2, t1, _ = brdf_terms(rho, conf, grid, _options(tree))
        if gray:
            gray_leaves(t2 + (t1 or []))
        levels["2d"] = [Basis(t2)]
        if tree.level == "1d":
            if t1 is None:
                raise ISTError(f"{where}: a 1D tree on an anisotropic grid cannot be")
            levels["1d"] = [Basis(t1)]
    # Energy: undo the old basis's scale (its gain), then conserve the new one's.
    old_gain = term_gains(tree.weights, tree.mask)[K]        # (C,)
    weights = np.array(tree.weights, np.float32, copy=True)
    wk = weights[K].astype(np.float64) / old_gain
    if gray:
        wk = wk * colour
    weights[K] = wk.astype(np.float32)
    before = float(np.max(weights[K]))
    conserve_energy(levels, weights[K:K + 1], grid)
    scale = float(np.max(weights[K]) / before) if before > 0 else 1.0
    new_basis = levels[tree.level][0] if tree.level != "tabular" else Basis([])
    new_basis.tabular = levels["tabular"][0].tabular
    bases = list(tree.bases)
    bases[K] = new_basis
    energy = basis_energy(new_basis, grid, use_tabular=True)
    record = {"basis": int(K), "from": source.name, "old_gain": [float(v) for v in old_gain],
              "energy_scale": scale, "energy": [float(v) for v in energy],
              "colour_to_weights": [float(v) for v in colour] if gray else None}
    prov = dict(tree.provenance or {})
    prov["transfers"] = list(prov.get("transfers") or []) + [record]
    record["note"] = f"errors.levels are the tree's before basis {K} was replaced"
    new = replace(tree, weights=weights, bases=bases, provenance=prov)
    if getattr(new, "pbr", None) is not None:
        new.pbr = None              # the old fit is not the new tree's (transfer_cmd re-fits)
    return new, record


def parse_from(spec: str):
    """'OTHER.ist:J' -> (Path, J); 'FILE.binary' (or any file) -> (Path, None)."""
    p = Path(spec)
    if p.is_file() or spec.lower().endswith(".binary"):
        return p, None
    head, sep, tail = spec.rpartition(":")
    if sep and tail.strip().lstrip("-").isdigit():
        return Path(head), int(tail)
    if p.is_dir():
        raise ISTError(f"{spec}: name the basis of the other tree as {spec}:J")
    raise ISTError(f"{spec}: neither a MERL .binary file nor OTHER.ist:J")
