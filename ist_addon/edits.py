"""Edits of a tree's leaves carried down to its tabular bases (issue 12, item 3).

The Principled fit (pbr/) and material transfer read each basis's tabular leaf, the
Tree-1 table the 2D and 1D levels were factored from (Section 4.3.2). When an editor
bends a curve or paints a 2D map, the table follows by the edit's own change:

    table'(c) = max(table(c) + rho'_t(c) - rho_t(c), 0)    at the grid's cell centres c

with rho_t, rho'_t the basis before and after the edit (evaluate.eval_basis). What the
factorization did not capture stays in the table; an unedited basis keeps its table bit
for bit. numpy only.
"""

import numpy as np

from .evaluate import centre_coords, eval_basis

__all__ = ["retabulate"]


def retabulate(before, after, bases):
    """Update after.bases[t].tabular in place for each t in `bases` (edited bases)."""
    from .pbr.fit import tree_grid
    grid = tree_grid(before)
    coords = centre_coords(grid)
    ok = grid.horizon_ok().reshape(grid.shape)[..., None]
    for t in bases:
        tab = after.bases[t].tabular
        if tab is None or not after.bases[t].terms:
            continue
        d = eval_basis(after.bases[t], coords) - eval_basis(before.bases[t], coords)
        d = np.broadcast_to(d, (grid.n_cells, 3)).reshape(*grid.shape, 3)[..., :tab.channels]
        new = np.where(ok, np.maximum(tab.values.astype(np.float64) + d, 0.0), tab.values)
        tab.values = new.astype(np.float32)
    return after
