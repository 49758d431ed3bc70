"""Section 5, step 3: refining each texel's frame against fixed basis BRDFs, and the
alternation decompose runs with it (normals/refine.py, alternate.alternate)."""

import numpy as np
import pytest

from ist_addon.capture import load_capture
from ist_addon.decompose import Options, decompose
from ist_addon.decompose_cmd import summary
from ist_addon.errors import ISTError
from ist_addon.grid import AnisoGrid, IsoGrid
from ist_addon.levels import grid_axes
from ist_addon.normals import angular_error, refine, tangent_error
from ist_addon.normals import synthetic as S
from ist_addon.normals import ward as WD
from ist_addon.synth import make_capture
from ist_addon.tree import Basis, Leaf, Term


def _true_basis(grid, rho_d, rho_s, ax, ay):
    """The Ward + Lambert BRDF tabulated at the grid's cell centres (a known basis)."""
    wi, wo = grid.centre_dirs()
    f = WD.ward_brdf(wi, wo, np.array([rho_d]), np.array([rho_s]), ax, ay)[..., 0]
    coords, names = grid_axes(grid)
    return Basis([], tabular=Leaf(names, coords, f.reshape(*grid.shape, 1), role="tabular"))


def _perturb(B, degrees, rng, n_angles):
    d = np.zeros((len(B), 3))
    d[:, :n_angles] = rng.normal(0.0, np.radians(degrees), (len(B), n_angles))
    return WD.rotate_frames(B, d)


@pytest.mark.parametrize("grid, material, n_angles", [
    (IsoGrid(), (0.5, 0.4, 0.15, 0.15), 2),
    (AnisoGrid(), (0.1, 0.6, 0.08, 0.3), 3),
])
def test_refinement_recovers_perturbed_frames_given_the_true_bases(grid, material, n_angles):
    rng = np.random.default_rng(1)
    n = S.embossed_normals(6, 6, rng=rng)
    t = S.rotating_tangents(n)
    wi, wo = S.gantry_directions(160, rng)
    obs_s = S.render(n, t, np.zeros((6, 6), int), [([material[0]] * 3, [material[1]] * 3) + material[2:]],
                     wi, wo)
    obs = refine.Observations.from_samples(obs_s)
    basis = _true_basis(grid, *material)
    weights = np.ones((1, 6, 6, 1), np.float32)
    model = refine.GrayModel([basis], weights, obs.index, use_tabular=True)
    B_true = WD.frames_from(n.reshape(-1, 3), t.reshape(-1, 3))
    B0 = _perturb(B_true, 4.0, rng, n_angles)
    B1, c0, c1, steps = refine.refine_frames(model, obs, B0, n_angles=n_angles, steps=32, chunk=9)
    B1s, _, c1s, _ = refine.refine_frames(model, obs, B0, n_angles=n_angles, steps=32, chunk=9, workers=1)
    assert np.array_equal(B1, B1s) and np.array_equal(c1, c1s)      # threads change nothing
    e0 = np.degrees(angular_error(B0[:, :, 2], B_true[:, :, 2])).mean()
    e1 = np.degrees(angular_error(B1[:, :, 2], B_true[:, :, 2])).mean()
    assert np.all(c1 <= c0) and np.all(steps >= 1)
    assert e0 > 2.5 and e1 < 0.25 * e0, (e0, e1)
    if n_angles == 3:
        t0 = np.degrees(tangent_error(B0[:, :, 0], B_true[:, :, 0], B_true[:, :, 2])).mean()
        t1 = np.degrees(tangent_error(B1[:, :, 0], B_true[:, :, 0], B_true[:, :, 2])).mean()
        assert t1 < 0.4 * t0, (t0, t1)     # psi is the weakest angle: a few texels take many steps


def test_refinement_rejects_bad_angle_counts():
    with pytest.raises(ValueError):
        refine.refine_frames(None, None, np.zeros((1, 3, 3)), n_angles=4)


@pytest.fixture(scope="module")
def embossed(tmp_path_factory):
    return load_capture(make_capture(tmp_path_factory.mktemp("rf") / "cap", preset="tiny", n_images=80,
                                     normals=True, seed=2))


def FAST(**kw):
    """Frames (Section 5) without the levels below the tables or the PBR fit, which they
    do not feed."""
    return Options(terms=2, normals="on", levels="tabular", pbr=False, **kw)


def test_decompose_records_the_alternation(embossed):
    tree = decompose(embossed, FAST(normal_iterations=2))
    rec = tree.errors["normals"]
    assert rec["init"] == "ward" and 1 <= rec["iterations"] <= 2
    trace = rec["trace"]
    assert len(trace) == rec["iterations"] + 1 and len(rec["refined"]) == rec["iterations"]
    assert all(np.isfinite(trace)) and rec["kept"] == int(np.argmin(trace))
    # with the bases fixed, the refinement never raises the error it started from
    assert all(r <= e + 1e-12 for r, e in zip(rec["refined"], trace))
    text = summary(tree, "t.ist", 1.0)
    assert f"{rec['iterations']} refinement iteration" in text and "error trace" in text
    # that the same capture and seed give the same frames: test_golden's normals case


def test_zero_iterations_keeps_the_ward_frames(embossed):
    tree = decompose(embossed, FAST(normal_iterations=0))
    rec = tree.errors["normals"]
    assert rec["iterations"] == 0 and len(rec["trace"]) == 1 and rec["kept"] == 0


@pytest.mark.parametrize("bad", [dict(normal_iterations=-1), dict(normal_iterations="x"),
                                 dict(normal_tol=1.5), dict(tangent_axis="up")])
def test_bad_normal_options_are_refused(bad):
    with pytest.raises(ISTError):
        Options(**bad).validate()


def test_factored_bases_are_baked_exactly_onto_the_grid():
    """A 1D-level basis (products of curves on the grid's knots) baked into one table
    predicts what evaluating every leaf does; an off-knot leaf is not baked."""
    grid = IsoGrid()
    coords, names = grid_axes(grid)
    rng = np.random.default_rng(2)
    leaves = [Leaf((a,), (c,), rng.uniform(0.1, 1.0, (len(c), 1))) for a, c in zip(names, coords)]
    tab = Leaf(names, coords, np.ones(grid.shape + (1,)), role="tabular")
    basis = Basis([Term(leaves)], tabular=tab)
    model = refine.GrayModel([basis], np.ones((1, 2, 2, 1), np.float32), np.arange(4))
    assert model.table is not None
    wi, wo = S.gantry_directions(400, rng)
    wi_l = np.broadcast_to(wi, (4,) + wi.shape)
    c = refine.half_diff_coords(wi_l, np.broadcast_to(wo, wi_l.shape))
    slow = np.mean(refine.eval_basis(basis, c), axis=-1)
    assert np.abs(model.rho(c)[..., 0] - slow).max() < 1e-6 * np.abs(slow).max()
    off = Leaf((names[0],), (coords[0] * 0.99,), leaves[0].values)
    assert refine.GrayModel([Basis([Term([off])], tabular=tab)], np.ones((1, 2, 2, 1)),
                            np.arange(4)).table is None
