"""Per-texel Principled maps on the lattice of the weight simplex (ist_addon/pbr/lattice.py).

The interpolation is exact on the simplex; pure texels keep their basis fit; a mixed
texel's one Principled BSDF is closer to the mix of its bases than the blend of their
parameters, pointwise at held-out direction pairs and in directional albedo.
"""

import numpy as np
import pytest

from ist_addon.grid import IsoGrid
from ist_addon.pbr import fit as F
from ist_addon.pbr.fit import BasisFit
from ist_addon.pbr.lattice import _albedo_rays, directional_albedo, kuhn, lattice_maps
from ist_addon.pbr.texels import blend_maps

TERRACOTTA = {"base_color": [0.8, 0.25, 0.1], "metallic": 0.0, "roughness": 0.65,
              "specular_ior_level": 0.5, "specular_tint": [1.0, 1.0, 1.0]}
BRASS = {"base_color": [0.9, 0.75, 0.35], "metallic": 1.0, "roughness": 0.25,
         "specular_ior_level": 0.5, "specular_tint": [1.0, 1.0, 1.0]}
NAMES = F.BASE


@pytest.mark.parametrize("K", [1, 2, 3, 5])
@pytest.mark.parametrize("n", [1, 3, 4])
def test_kuhn_weights_rebuild_every_point_from_lattice_nodes(K, n):
    rng = np.random.default_rng(K * 10 + n)
    a = rng.dirichlet(np.full(K, 0.5), 500)
    a[:K] = np.eye(K)                       # the corners, and points on the lattice
    a[K:K + 3] = rng.integers(0, n + 1, (3, K)) if K > 1 else 1
    a[K:K + 3] /= np.maximum(a[K:K + 3].sum(1, keepdims=True), 1)
    a[K:K + 3, 0] += 1 - a[K:K + 3].sum(1)
    nodes, lam = kuhn(a, n)
    assert nodes.shape == (500, K, K) and (nodes >= 0).all() and (nodes.sum(-1) == n).all()
    assert (lam >= 0).all() and np.allclose(lam.sum(1), 1.0)
    assert np.abs(np.einsum("pm,pmk->pk", lam, nodes / n) - a).max() < 1e-12


def _fits():
    return [BasisFit(dict(TERRACOTTA), 0.0, 0.0, 100), BasisFit(dict(BRASS), 0.0, 0.0, 100)]


def _texels(params, i):
    return {k: np.asarray(v)[i] for k, v in params.items()}


def test_pure_texels_keep_their_basis_and_mixed_ones_beat_the_blend():
    grid = IsoGrid()
    w = np.array([1.0, 0.0, 0.5, 0.4, 0.85])              # terracotta's weight per texel
    weights = np.stack([w, 1 - w])[:, None, :, None]      # (K=2, H=1, W=5, C=1)
    weights[:, 0, 1] *= 0.8                               # a pure brass texel at 0.8 scale
    fits = _fits()
    lat = {k: v[0] for k, v in lattice_maps(weights, fits, NAMES, grid).items()}
    blend = {k: v[0] for k, v in blend_maps(weights, fits, NAMES).items()}
    # pure texels: the basis parameters, base colour times the weight
    assert np.allclose(lat["base_color"][0], TERRACOTTA["base_color"], atol=1e-6)
    assert np.allclose(lat["base_color"][1], 0.8 * np.array(BRASS["base_color"]), atol=1e-6)
    assert lat["roughness"][0] == pytest.approx(0.65) and lat["metallic"][1] == pytest.approx(1.0)
    # mixed texels against the Mix Shader of the two bases, at directions no fit used
    rng = np.random.default_rng(5)

    def cosine(n):
        u1, u2 = rng.random(n), rng.random(n)
        r = np.sqrt(u1)
        return np.stack([r * np.cos(2 * np.pi * u2), r * np.sin(2 * np.pi * u2), np.sqrt(1 - u1)], -1)
    wi, wo = cosine(4000), cosine(4000)
    ai, aos = _albedo_rays()
    mixed = [2, 3, 4]                     # 0.5 and 0.4 between nodes, 0.85 near the corner
    errs = []
    for i in mixed:
        t = w[i]
        true = (t * F.cell_model(TERRACOTTA, wi, wo, 0) + (1 - t) * F.cell_model(BRASS, wi, wo, 0))
        true_alb = (t * directional_albedo(TERRACOTTA, ai, aos) +
                    (1 - t) * directional_albedo(BRASS, ai, aos))
        err = {}
        for name, maps in (("lattice", lat), ("blend", blend)):
            p = _texels(maps, i)
            P = F.cell_model(p, wi, wo, 0)
            point = np.sqrt(np.mean((P - true) ** 2 * wi[:, 2:] * wo[:, 2:]) /
                            np.mean(true ** 2 * wi[:, 2:] * wo[:, 2:]))
            alb = np.sqrt(np.mean((directional_albedo(p, ai, aos) - true_alb) ** 2) /
                          np.mean(true_alb ** 2))
            err[name] = (point, alb)
        print(f"\n[lattice] terracotta {t:.2f} + brass: pointwise / albedo relative RMS "
              f"lattice {err['lattice'][0]:.4f} / {err['lattice'][1]:.4f}, "
              f"blend {err['blend'][0]:.4f} / {err['blend'][1]:.4f}")
        errs.append(err)
        assert err["lattice"][0] < err["blend"][0] and err["lattice"][1] < 0.1
    for e in errs[:2]:                    # the two-lobe texels: the blend is far off
        assert e["lattice"][0] < 0.5 * e["blend"][0] and e["lattice"][1] < 0.5 * e["blend"][1]


def test_empty_texels_take_the_defaults_like_the_blend():
    """Texels without weight (outside the sample), alone or beside pure ones: the blend's
    defaults; a pure texel: its basis. No node fit is needed for either."""
    grid, fits = IsoGrid(), _fits()
    for lit in (False, True):
        w = np.zeros((2, 2, 3, 1))
        if lit:
            w[1, 0, 2] = 0.7
        lat, blend = lattice_maps(w, fits, NAMES, grid), blend_maps(w, fits, NAMES)
        for k in NAMES:
            assert np.allclose(lat[k], blend[k], rtol=1e-6, atol=1e-7), (lit, k)
