"""The 1D level refitted as a whole on the basis table (ist_addon/backfit.py)."""

import numpy as np

from ist_addon.backfit import Curves, backfit, objective, table
from ist_addon.grid import IsoGrid
from ist_addon.levels import grid_axes

N_H, N_D, N_P = 100, 30, 15


def _axes():
    (th, td, pd), _ = grid_axes(IsoGrid())
    return th, td, pd


def _truth():
    """A table that is exactly a 1D level: a GGX-like f_1, a Fresnel-like s_1, a phi_d
    curve; the diffuse term faded (levels.fade_d's form)."""
    th, td, pd = _axes()
    f1 = 1.0 / (1.0 + (np.tan(th) / 0.15) ** 2) ** 2
    col = np.array([1.0, 0.7, 0.4])
    s = 0.1 + 0.05 * np.cos(td)[:, None] * col
    r0 = 0.6 + 0.4 * np.cos(pd)
    top0 = r0.max()
    diffuse = Curves(s * np.cos(td)[:, None] ** 2, s * np.sin(td)[:, None] ** 2 * top0, r0 / top0, True)
    spec = Curves(2.0 * (1 + np.sin(td)[:, None] ** 4) * col, 0.3 * np.sin(td)[:, None] * col,
                  0.5 + 0.5 * np.sin(pd) ** 2, False)
    return f1, [diffuse, spec]


def _table(f1, terms):
    g = [c.a[:, None, :] + c.b[:, None, :] * c.r[None, :, None] for c in terms]
    return g[0][None] + f1[:, None, None, None] * g[1][None]


def _weights(seed=0, share=0.15):
    rng = np.random.default_rng(seed)
    live = rng.random((N_H, N_D, N_P, 1)) < share
    return np.where(live, rng.uniform(0.2, 1.0, (N_H, N_D, N_P, 1)), 0.0) * np.ones(3)


def _start(f1, terms):
    """A wrong start: f_1 twice as wide, the theta_d curves off by 30% (a faded term's
    both by the same factor: the phi_d curves, which backfit keeps, carry its form)."""
    th, _, _ = _axes()
    wide = 1.0 / (1.0 + (np.tan(th) / 0.3) ** 2) ** 2
    return wide, [c._replace(a=c.a * 1.3, b=c.b * (1.3 if c.faded else 0.7)) for c in terms]


def test_backfit_recovers_an_exact_1d_table_from_a_wrong_start():
    f1, terms = _truth()
    R, C2 = _table(f1, terms), _weights()
    f0, t0 = _start(f1, terms)
    got_f, got, n_iter = backfit(R, C2, f0, t0, _axes()[1], tol=1e-12, max_iter=400)
    t = table(R, C2)
    before, after = objective(t, f0, t0), objective(t, got_f, got)
    err = np.sqrt(np.sum(C2 * (_table(got_f, got) - R) ** 2) / np.sum(C2 * R ** 2))
    print(f"\n[backfit] objective {before:.3e} -> {after:.3e} in {n_iter} iterations; "
          f"relative error on the table {err:.2e}")
    assert after < 1e-12 * before and err < 1e-6
    assert np.all(np.diff(got_f) <= 1e-12) and got_f.max() == 1.0        # monotone, value 1 at top
    assert np.isclose(got[1].r.max(), 1.0) and np.isclose(got[0].r.max(), 1.0)
    # the faded term keeps its form: b / a = tan^2 theta_d times one constant on every row
    td = _axes()[1]
    ratio = got[0].b / np.maximum(got[0].a, 1e-300) / np.tan(td)[:, None] ** 2
    live = got[0].a > 1e-9
    assert np.allclose(ratio[live], ratio[live].mean(), rtol=1e-6)
    assert got[0].faded and not got[1].faded


def test_each_iteration_lowers_the_objective():
    f1, terms = _truth()
    R, C2 = _table(f1, terms), _weights(seed=1, share=0.05)
    R = R * (1 + 0.05 * np.random.default_rng(2).standard_normal(R.shape))     # not exact
    f0, t0 = _start(f1, terms)
    t = table(R, C2)
    objs = [objective(t, f0, [c._replace() for c in t0])]
    for n in (1, 2, 4, 8, 16):
        f, c, _ = backfit(R, C2, f0, t0, _axes()[1], tol=0.0, max_iter=n)
        objs.append(objective(t, f, c))
    print(f"\n[backfit] objective by iterations 0,1,2,4,8,16: {', '.join(f'{o:.4e}' for o in objs)}")
    assert all(b <= a * (1 + 1e-9) for a, b in zip(objs, objs[1:]))
    assert objs[-1] < 0.5 * objs[0]


def test_a_flat_phi_d_curve_and_empty_rows_give_finite_curves():
    """r = 1 everywhere makes a free term's two columns coincide (a measured isotropic
    BRDF transferred in); theta_d rows without any weight must stay finite too."""
    f1, terms = _truth()
    terms[1] = terms[1]._replace(r=np.ones(N_P))
    R, C2 = _table(f1, terms), _weights(seed=3)
    C2[:, 20:25] = 0.0
    got_f, got, _ = backfit(R, C2, f1, terms, _axes()[1])
    assert np.all(np.isfinite(got_f)) and all(np.all(np.isfinite(x)) for c in got for x in c[:3])
    t = table(R, C2)
    assert objective(t, got_f, got) <= objective(t, f1, terms) + 1e-12


def test_no_weight_leaves_the_start_alone():
    f1, terms = _truth()
    R = _table(f1, terms)
    got_f, got, n = backfit(R, np.zeros_like(R), f1, terms, _axes()[1])
    assert n == 0 and np.array_equal(got_f, f1)
    assert all(np.array_equal(x, y) for c, d in zip(got, terms) for x, y in zip(c[:3], d[:3]))
