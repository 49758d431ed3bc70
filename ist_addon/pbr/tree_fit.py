"""A whole tree's Principled fit: every basis (fit.py), then the texel maps (lattice.py).

    result = fit_tree(tree)                    # cells from the tree's capture (cells.py)
    result = fit_tree(tree, conf=conf)         # decompose: its own cell confidence

Neither the per-basis fits nor the lattice nodes depend on the texel count; the maps are
one vectorised interpolation.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import ISTError
from . import fit as F
from ..purity import term_gains
from .cells import tree_cell_confidence
from .lattice import STEPS, lattice_maps
from .texels import used_names


@dataclass
class TreeFit:
    bases: list             # fit.BasisFit per basis
    names: tuple            # the parameters the maps carry
    maps: dict              # name -> (H, W) or (H, W, 3) float32
    grid: object
    conf: np.ndarray        # (n_cells,) the cells' confidence the fit used
    cells_source: str
    method: str = "lattice"
    steps: int = STEPS


def fit_tree(tree, conf=None, capture=None, coat="auto", progress=None):
    """Fit every basis of `tree` and build its texel maps. conf (n_cells,) or (K, n_cells)
    confidence of the grid cells (None: derived, cells.tree_cell_confidence; capture
    names the capture to derive it from). progress(done, total, message) per basis."""
    grid = F.tree_grid(tree)
    rho = F.basis_tables(tree, grid)
    if conf is None:
        conf, source = tree_cell_confidence(tree, grid, capture)
    else:
        source = "given"
    conf = np.asarray(conf, np.float64)
    if conf.ndim == 3:              # decompose's (K, n_cells, 3): any channel, mean basis
        conf = conf.mean(axis=(0, 2))
    elif conf.ndim == 2:
        conf = conf.mean(axis=0)
    if conf.shape != (grid.n_cells,):
        raise ISTError(f"cell confidence has shape {conf.shape}, the grid {grid.n_cells} cells")
    # Each basis at its purest texels' scale (purity.term_gains, Section 4.3.1 moved the
    # energy into the weights), so base colour is the material's albedo, not clipped.
    gains = np.broadcast_to(term_gains(tree.weights, tree.mask), (tree.n_terms, 3))
    rho = rho * gains[:, None, :]
    all_cells = F.measured_cells(grid, rho, conf)
    if all_cells.weight.size < 20:
        raise ISTError(f"only {all_cells.weight.size} grid cells were measured "
                       f"(confidence > {F.CONF_MIN}, {source}): too few to fit a Principled BSDF")
    cells = F.fit_cells(all_cells)
    aniso = grid.kind == "anisotropic"
    fits = []
    for k in range(tree.n_terms):
        fits.append(F.fit_basis(cells, all_cells, k, anisotropic=aniso, coat=coat))
        fits[-1].gain = gains[k].tolist()
        if progress is not None:
            progress(k + 1, 2 * tree.n_terms, f"basis {k}: relative error {fits[-1].rel_rms:.4f}")
    names = used_names(fits, aniso)
    node_progress = None if progress is None else (
        lambda d, t, msg: progress(tree.n_terms * (1 + d / t), 2 * tree.n_terms, msg))
    maps = lattice_maps(tree.weights, fits, names, grid, progress=node_progress)
    return TreeFit(fits, names, maps, grid, conf, source)
