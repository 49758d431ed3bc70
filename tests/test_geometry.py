"""Per-texel geometry against hand computation (docs/capture-format.md, "Frame and pixel model")."""

import math

import numpy as np
import pytest

from capture_fixtures import default_entries, write_capture, write_exr_raw, write_oiio
from ist_addon.capture import load_capture, read_image
from ist_addon.geometry import directions, observe, row_blocks, texel_positions, unit_normals
from ist_addon.model import Emitter


def _cap(tmp_path, entries, size=(4, 2), size_m=(0.4, 0.2), **extra):
    man = dict(extra)
    man["size_m"] = list(size_m) if size_m is not None else None
    d = write_capture(tmp_path / "cap", entries=entries, size=size, manifest_extra=man)
    return load_capture(d)


def _unit(v):
    n = math.sqrt(sum(x * x for x in v))
    return [x / n for x in v]


def test_texel_positions_hand_values(tmp_path):
    cap = _cap(tmp_path, default_entries(n=1))
    pos = texel_positions(cap)
    assert pos.shape == (2, 4, 3) and pos.dtype == np.float64
    assert pos[0, 0] == pytest.approx([-0.15, 0.05, 0.0])     # top-left: -x, +y
    assert pos[1, 3] == pytest.approx([0.15, -0.05, 0.0])     # bottom-right
    assert pos[0, 2] == pytest.approx([0.05, 0.05, 0.0])
    np.testing.assert_array_equal(texel_positions(cap, rows=slice(1, 2)), pos[1:2])


def test_texel_positions_default_size_for_distant(tmp_path):
    cap = _cap(tmp_path / "a", default_entries(n=1), size_m=None)
    assert cap.size_m is None
    pos = texel_positions(cap)
    assert pos[0, 0] == pytest.approx([-0.375, 0.25, 0.0])     # unit square


def test_directions_distant_and_point():
    pos = np.array([[0.0, 0.0, 0.0], [0.1, -0.2, 0.0]])
    d, r = directions(Emitter("distant", np.array([0.0, 0.6, 0.8])), pos)
    assert r is None and d.shape == (2, 3)
    np.testing.assert_allclose(d, [[0, 0.6, 0.8]] * 2)
    d, r = directions(Emitter("point", np.array([0.1, 0.2, 0.3])), pos)
    np.testing.assert_allclose(r, [math.sqrt(0.01 + 0.04 + 0.09), math.sqrt(0.0 + 0.16 + 0.09)])
    np.testing.assert_allclose(d[0], _unit([0.1, 0.2, 0.3]))
    np.testing.assert_allclose(d[1], _unit([0.0, 0.4, 0.3]))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)


def test_distant_f_r_and_normalized_direction(tmp_path):
    es = default_entries(n=1)
    es[0]["light"] = {"direction": [0.0, 3.0, 4.0]}          # normalized on load
    es[0]["light_intensity"] = [2.0, 4.0, 8.0]
    cap = _cap(tmp_path, es)
    e = cap.entries[0]
    np.testing.assert_allclose(e.light.vec, [0, 0.6, 0.8])
    rgb = np.full((2, 4, 3), 0.8, np.float32)
    valid = np.ones((2, 4, 3), bool)
    valid[1, 1, 2] = False
    ob = observe(cap, e, rgb, valid)
    assert ob.n == 8 and ob.wi.dtype == np.float32 and ob.f_r.dtype == np.float32
    np.testing.assert_allclose(ob.cos_i, 0.8)
    np.testing.assert_allclose(ob.E, [[2, 4, 8]] * 8)
    expect = 0.8 / (np.array([2.0, 4.0, 8.0]) * 0.8)
    np.testing.assert_allclose(ob.f_r[0], expect, rtol=1e-6)
    k = 1 * 4 + 1                                 # row-major texel index of (1, 1)
    assert ob.conf[k].tolist() == [1, 1, 0] and ob.f_r[k, 2] == 0
    assert ob.conf.sum() == 8 * 3 - 1


def test_point_light_inverse_square_and_perspective_camera(tmp_path):
    L = [0.05, -0.02, 0.3]
    C = [-0.1, 0.05, 0.5]
    es = default_entries(n=1)
    es[0]["light"] = {"position": L}
    es[0]["view"] = {"position": C}
    es[0]["light_intensity"] = [3.0, 3.0, 6.0]
    cap = _cap(tmp_path, es)
    e = cap.entries[0]
    rgb = np.ones((2, 4, 3), np.float32)
    ob = observe(cap, e, rgb, np.ones_like(rgb, bool))
    for (r, c) in [(0, 0), (0, 3), (1, 0), (1, 3), (1, 2)]:
        x = ((c + 0.5) / 4 - 0.5) * 0.4
        y = (0.5 - (r + 0.5) / 2) * 0.2
        dl = [L[0] - x, L[1] - y, L[2]]
        dv = [C[0] - x, C[1] - y, C[2]]
        r2 = sum(v * v for v in dl)
        k = r * 4 + c
        np.testing.assert_allclose(ob.wi[k], _unit(dl), rtol=1e-6)
        np.testing.assert_allclose(ob.wo[k], _unit(dv), rtol=1e-6)
        cos_i = L[2] / math.sqrt(r2)
        assert ob.cos_i[k] == pytest.approx(cos_i, rel=1e-6)
        assert ob.cos_o[k] == pytest.approx(C[2] / math.sqrt(sum(v * v for v in dv)), rel=1e-6)
        np.testing.assert_allclose(ob.E[k], np.array([3.0, 3.0, 6.0]) / r2, rtol=1e-6)
        np.testing.assert_allclose(ob.f_r[k], 1.0 / (np.array([3.0, 3.0, 6.0]) / r2 * cos_i), rtol=1e-5)
    # Different texels see different directions.
    assert not np.allclose(ob.wo[0], ob.wo[7])


def test_round_trip_through_exr(tmp_path):
    """Render pixel = f_r E cos(theta_i) into an EXR with a point light; observe recovers f_r."""
    w, h = 16, 12
    L = [0.02, 0.03, 0.15]
    es = default_entries(n=1)
    es[0].update(light={"position": L}, view={"position": [0, 0, 0.4]}, light_intensity=[0.5, 1, 2],
                 exposure=2.0)
    d = write_capture(tmp_path / "cap", entries=es, manifest_extra={"size_m": [0.16, 0.12]},
                      write_images=False)
    r, c = np.mgrid[0:h, 0:w]
    x = ((c + 0.5) / w - 0.5) * 0.16
    y = (0.5 - (r + 0.5) / h) * 0.12
    dl = np.stack([L[0] - x, L[1] - y, np.full_like(x, L[2])], axis=2)
    r2 = (dl ** 2).sum(axis=2)
    cos = L[2] / np.sqrt(r2)
    f_true = np.stack([0.1 + 0.01 * c, 0.2 + 0.0 * r, 0.05 + 0.02 * r], axis=2)
    E = np.array([0.5, 1, 2])[None, None, :] / r2[..., None]
    pixel = f_true * E * cos[..., None] * 2.0               # times exposure
    write_exr_raw(d / es[0]["file"], pixel)
    cap = load_capture(d)
    e = cap.entries[0]
    rgb, valid = read_image(cap, e)
    ob = observe(cap, e, rgb, valid)
    np.testing.assert_allclose(ob.f_r, f_true.reshape(-1, 3), rtol=1e-5)
    assert ob.conf.min() == 1.0
    # Chunked rows give the same result, with whole-image or block inputs.
    parts = [observe(cap, e, rgb, valid, rows=rs) for rs in row_blocks(cap, max_texels=40)]
    assert len(parts) > 2
    np.testing.assert_array_equal(np.concatenate([p.f_r for p in parts]), ob.f_r)
    blk = observe(cap, e, rgb[3:7], valid[3:7], rows=slice(3, 7))
    np.testing.assert_array_equal(blk.f_r, ob.f_r[3 * w:7 * w])
    np.testing.assert_array_equal(blk.wi, ob.wi[3 * w:7 * w])


def test_conf_zero_for_mask_saturation_and_horizon(tmp_path):
    m = np.full((2, 4), 255, np.uint8)
    m[0, 1] = 0
    d = write_capture(tmp_path / "cap", entries=default_entries(n=1), size=(4, 2),
                      manifest_extra={"mask": "mask.png", "size_m": [0.4, 0.2]})
    write_oiio(d / "mask.png", m)
    cap = load_capture(d)
    e = cap.entries[0]
    rgb = np.ones((2, 4, 3), np.float32)
    valid = np.ones_like(rgb, bool)
    valid[1, 3, 0] = False
    ob = observe(cap, e, rgb, valid)
    assert ob.conf[1].tolist() == [0, 0, 0]                 # outside the mask
    assert ob.conf[7].tolist() == [0, 1, 1]                 # saturated red
    assert ob.conf.sum() == 8 * 3 - 3 - 1
    # Per-texel normals: the light (zenith 10 deg, azimuth 0) falls below some horizons.
    normals = np.tile([0.0, 0.0, 1.0], (8, 1))
    normals[2] = [-1.0, 0.0, 0.0]          # faces away from the light: cos_i < 0
    normals[4] = [0.0, 0.0, 2.0]           # not unit: normalized
    normals[5] = [0.0, -1.0, 0.01]         # camera (0,0,1) nearly grazing but above
    normals[6] = [0.0, 1.0, -0.01]         # camera below
    obn = observe(cap, e, rgb, valid, normals=normals)
    assert obn.cos_i[2] < 0 and obn.conf[2].tolist() == [0, 0, 0] and obn.f_r[2].tolist() == [0, 0, 0]
    assert obn.cos_i[4] == pytest.approx(ob.cos_i[4])
    assert obn.conf[5].tolist() == [1, 1, 1]
    assert obn.cos_o[6] < 0 and obn.conf[6].tolist() == [0, 0, 0]
    assert np.isfinite(obn.f_r).all()
    # Normalized once (a stream of images over the same rows): the same bits.
    obu = observe(cap, e, rgb, valid, normals=unit_normals(normals), unit=True)
    for a in ("wi", "wo", "cos_i", "cos_o", "E", "f_r", "conf"):
        assert np.array_equal(getattr(obu, a).view(np.uint32), getattr(obn, a).view(np.uint32))


def test_theta_i_from_plus_z(tmp_path):
    es = default_entries(n=3)
    cap = _cap(tmp_path, es)
    rgb = np.ones((2, 4, 3), np.float32)
    for i, e in enumerate(cap.entries):
        ob = observe(cap, e, rgb, np.ones_like(rgb, bool))
        assert float(ob.cos_i[0]) == pytest.approx(math.cos(math.radians(10 + 20 * i)), rel=1e-6)


def test_coloured_light_zero_channel(tmp_path):
    es = default_entries(n=1)
    es[0]["light_intensity"] = [2.0, 0.0, 1.0]
    cap = _cap(tmp_path, es)
    rgb = np.full((2, 4, 3), 0.5, np.float32)
    ob = observe(cap, cap.entries[0], rgb, np.ones_like(rgb, bool))
    assert ob.conf[:, 1].max() == 0 and ob.conf[:, [0, 2]].min() == 1
    assert np.isfinite(ob.f_r).all() and ob.f_r[:, 1].max() == 0
    np.testing.assert_allclose(ob.f_r[:, 2], 0.5 / ob.cos_i, rtol=1e-6)
