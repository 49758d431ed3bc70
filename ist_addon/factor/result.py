"""The one result type every factorization returns (Sections 4.1, 4.2)."""

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Factorization:
    """V ~ W H.

    W: (n, k) float32 blending weights; H: (k, m) float64 basis.
    objective: the objective after every half-step (ACLS family: the initial value, then
    one value after each W-step and each H-step, and after each SACLS rescaling step),
    never increasing for the ACLS family. n_iter: iterations behind that trace (for a
    coarse-to-fine SACLS run, the full-data ones; params['sample_iters'] has the rest).
    rms: root mean square of the (confidence-weighted) residual over the data entries.
    params: the settings used, including lam/mu in absolute units and var_V.
    """

    W: np.ndarray
    H: np.ndarray
    objective: list
    n_iter: int
    converged: bool
    method: str
    params: dict = field(default_factory=dict)
    rms: float = float("nan")

    @property
    def k(self):
        return self.H.shape[0]

    def reconstruct(self):
        return (self.W.astype(np.float64) @ self.H).astype(np.float32)
