"""The ACLS factorization family (Lawrence et al. 2006, Section 4), Blender-free.

acls / sacls: alternating constrained least squares with sparsity, confidence weights
and constraints on H; project / fit_subsampled: large data; pca / nmf /
kmeans_reproject: the baselines of Section 4.1; factor_brdf: the BRDF level with value
and monotonicity constraints (Section 4.3.2). All return a Factorization.
"""

from .acls import acls, sacls
from .baselines import kmeans_reproject, nmf, pca
from .brdf import BRDFFactors, factor_brdf
from .constraints import HConstraints, brdf_constraints, energy_constraint, monotone_rows, value_rows
from .kmeans import kmeans
from .large import fit_subsampled, project
from .nnqp import kkt_violation, nnqp
from .qp import solve_qp
from .result import Factorization
from .wupdate import w_update

__all__ = [
    "acls", "sacls", "pca", "nmf", "kmeans_reproject", "factor_brdf", "BRDFFactors",
    "HConstraints", "brdf_constraints", "energy_constraint", "monotone_rows", "value_rows",
    "kmeans", "project", "fit_subsampled", "nnqp", "kkt_violation", "solve_qp",
    "Factorization", "w_update",
]
