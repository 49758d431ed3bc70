"""Normal and tangent maps (Section 5, Tree 3): the per-texel Ward fit with free frame
that initializes them (on per-texel subsets of the observations, subset.py), the
Lambertian photometric-stereo baseline, and the Ward baselines of Figures 16-17
(per-texel and k-means-clustered Ward fits)."""

from .fit import WardFit, angular_error, fit_ward, lm_ward, tangent_error
from .lambert import lambert_albedo, lambertian_normals
from .samples import Samples, gather_samples, unflatten

__all__ = ["Samples", "WardFit", "angular_error", "fit_ward", "gather_samples",
           "lambert_albedo", "lambertian_normals", "lm_ward", "tangent_error", "unflatten"]
