"""The Section 5 generic BRDF (Ward + Lambert in a rotated frame): values, analytic
derivatives against finite differences, frame helpers."""

import numpy as np
import pytest

from ist_addon.normals import ward as W
from ist_addon.normals.fit import canonical


def _directions(rng, M, zmin):
    v = rng.normal(size=(M, 3))
    v[:, 2] = np.abs(v[:, 2]) + zmin
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.fixture
def setup():
    rng = np.random.default_rng(3)
    n = 6
    B = W.frames_from(rng.normal(size=(n, 3)) * [0.4, 0.4, 0.0] + [0, 0, 1], rng.normal(size=(n, 3)))
    wi, wo = _directions(rng, 80, 0.05), _directions(rng, 80, 0.4)
    theta = np.log(np.column_stack([rng.uniform(0.05, 0.3, n), rng.uniform(0.2, 1.0, n),
                                    rng.uniform(0.08, 0.4, n), rng.uniform(0.05, 0.2, n)]))
    return B, wi, wo, theta


def _radiance(B, wi, wo, theta, jac=False, dtype=np.float64):
    h = W.half_vectors(wi, wo).astype(dtype)
    wi, wo = wi.astype(dtype), wo.astype(dtype)
    return W.ward_radiance(W.local(B, wi), W.local(B, wo), W.local(B, h), theta, jacobian=jac)


def test_radiance_matches_the_ward_formula(setup):
    B, wi, wo, theta = setup
    I = _radiance(B, wi, wo, theta)
    kd, ks, ax, ay = np.exp(theta).T
    for k in range(len(B)):
        t, b, n = B[k].T
        h = wi + wo
        h /= np.linalg.norm(h, axis=1, keepdims=True)
        ci, co = wi @ n, wo @ n
        e = ((h @ t / ax[k]) ** 2 + (h @ b / ay[k]) ** 2) / (h @ n) ** 2
        spec = ks[k] * np.exp(-e) / (4 * np.pi * ax[k] * ay[k] * np.sqrt(np.maximum(ci, 1e-3) *
                                                                          np.maximum(co, 1e-2)))
        ref = np.where(ci > 0, ci * (kd[k] + spec), 0.0)
        np.testing.assert_allclose(I[k], ref, rtol=1e-10, atol=1e-12)
    # and ward_brdf (the f_r form) times the cosine gives the same radiance
    wi_l, wo_l = W.local(B, wi), W.local(B, wo)
    f = W.ward_brdf(wi_l, wo_l, (np.pi * kd)[:, None, None], ks[:, None, None], ax[:, None],
                    ay[:, None])
    np.testing.assert_allclose(f[..., 0] * np.maximum(wi_l[..., 2], 0), I, rtol=1e-10, atol=1e-12)


def test_analytic_jacobian_matches_finite_differences(setup):
    B, wi, wo, theta = setup
    _, J = _radiance(B, wi, wo, theta, jac=True)
    eps = 1e-6
    for k in range(W.N_PARAMS):
        if k < 3:
            d = np.zeros((len(B), 3))
            d[:, k] = eps
            ip, im = (_radiance(W.rotate_frames(B, s * d), wi, wo, theta) for s in (1, -1))
        else:
            tp, tm = theta.copy(), theta.copy()
            tp[:, k - 3] += eps
            tm[:, k - 3] -= eps
            ip, im = _radiance(B, wi, wo, tp), _radiance(B, wi, wo, tm)
        fd = (ip - im) / (2 * eps)
        scale = np.abs(fd).max()
        assert scale > 0
        assert np.abs(fd - J[:, k]).max() < 1e-5 * scale, f"parameter {k}"


def test_float32_evaluation_agrees_with_float64(setup):
    B, wi, wo, theta = setup
    I64, J64 = _radiance(B, wi, wo, theta, jac=True)
    I32, J32 = _radiance(B, wi, wo, theta, jac=True, dtype=np.float32)
    assert I32.dtype == np.float32 and J32.dtype == np.float32
    np.testing.assert_allclose(I32, I64, rtol=2e-4, atol=1e-6 * np.abs(I64).max())
    np.testing.assert_allclose(J32, J64, rtol=2e-3, atol=1e-5 * np.abs(J64).max())


def test_rotations_and_frame_angles():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(50, 3)) * [0.5, 0.5, 0.0] + [0, 0, 1]
    B = W.frames_from(n, rng.normal(size=(50, 3)))
    np.testing.assert_allclose(np.einsum("nji,njk->nik", B, B), np.broadcast_to(np.eye(3), B.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(B), 1.0, atol=1e-12)
    # a rotation about the frame's own z turns the tangent by that angle, keeps n
    psi = rng.uniform(-1, 1, 50)
    R = W.rotate_frames(B, np.column_stack([np.zeros(50), np.zeros(50), psi]))
    np.testing.assert_allclose(R[..., 2], B[..., 2], atol=1e-12)
    _, _, p0 = W.frame_angles(B)
    _, _, p1 = W.frame_angles(R)
    np.testing.assert_allclose(np.angle(np.exp(1j * (p1 - p0))), psi, atol=1e-9)
    # frame_angles gives the normal's polar and azimuth angles
    th, ph, _ = W.frame_angles(B)
    nn = B[..., 2]
    np.testing.assert_allclose(np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph),
                                                np.cos(th)]), nn, atol=1e-12)
    # the reference tangent of +z is +x
    np.testing.assert_allclose(W.reference_tangent(np.array([[0.0, 0, 1]])), [[1.0, 0, 0]])


def test_canonical_swaps_to_alpha_x_ge_alpha_y_without_changing_the_brdf(setup):
    B, wi, wo, theta = setup
    theta = theta.copy()
    theta[:3, W.P_AX], theta[:3, W.P_AY] = np.log(0.05), np.log(0.3)   # alpha_x < alpha_y
    B2, th2 = canonical(B, theta)
    assert np.all(th2[:, W.P_AX] >= th2[:, W.P_AY])
    assert not np.allclose(B2[:3], B[:3])
    np.testing.assert_allclose(_radiance(B2, wi, wo, th2), _radiance(B, wi, wo, theta),
                               rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(B2), 1.0, atol=1e-12)
