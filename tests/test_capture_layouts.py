"""The three layouts (ist-capture v1, DiLiGenT, RTI .lp) and capture_hash."""

import json
import os

import numpy as np
import pytest

from capture_fixtures import H, W, listing, ramp, write_capture, write_diligent, write_oiio
from ist_addon.capture import capture_hash, load_capture, read_image
from ist_addon.errors import CaptureError
from ist_addon.geometry import observe


def test_ist_capture_loads_folder_or_manifest(tmp_path):
    es = [
        {"file": "images/a.exr", "light": {"direction": [0, 0, 2]}, "view": {"direction": [0, 0, 1]}},
        {"file": "images/b.exr", "light": {"position": [0.01, 0.02, 0.2]},
         "view": {"position": [0, 0, 0.3]}, "light_intensity": [2, 3, 4], "exposure": 0.5,
         "vendor_key": "ignored"},
    ]
    d = write_capture(tmp_path / "cap", entries=es, manifest_extra={"extra_top": {"x": 1}})
    before = listing(tmp_path)
    for path in (d, d / "capture.json"):
        cap = load_capture(path)
        assert cap.layout == "ist-capture" and cap.n_images == 2
        assert (cap.width, cap.height) == (W, H)
        assert cap.path == (d / "capture.json").absolute() and cap.root == d.absolute()
        assert cap.size_m == (0.08, 0.06) and cap.color_space == "linear" and cap.planar
        a, b = cap.entries
        assert a.file.is_absolute() and a.file == (d / "images/a.exr").resolve()
        assert a.name == "images/a.exr" and a.label == "entry 0 (images/a.exr)"
        np.testing.assert_allclose(a.light.vec, [0, 0, 1])
        np.testing.assert_allclose(a.intensity, [1, 1, 1])
        assert a.exposure == 1.0
        assert b.light.kind == "point" and b.view.kind == "point"
        np.testing.assert_allclose(b.light.vec, [0.01, 0.02, 0.2])
        np.testing.assert_allclose(b.intensity, [2, 3, 4])
        assert b.exposure == 0.5
        assert not cap.all_distant
        assert cap.mask.all()
    assert listing(tmp_path) == before


def test_diligent_layout(tmp_path):
    d = write_diligent(tmp_path / "ball", n=4)
    before = listing(tmp_path)
    cap = load_capture(d)
    assert cap.layout == "diligent" and cap.n_images == 4 and not cap.planar
    assert (cap.width, cap.height) == (W, H) and cap.size_m is None
    assert cap.extras["normals_gt"] == d.absolute() / "Normal_gt.mat"
    assert cap.mask.sum() == (H - 2) * (W - 2) and not cap.mask[0].any()
    for i, e in enumerate(cap.entries):
        assert e.view.kind == "distant" and e.view.vec.tolist() == [0, 0, 1]
        assert e.light.kind == "distant"
        th, ph = np.radians(15 + 5 * i), np.radians(90 * i)
        np.testing.assert_allclose(e.light.vec, [np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph),
                                                 np.cos(th)], atol=1e-6)
        np.testing.assert_allclose(e.intensity, [1.0 + i, 2.0, 3.0])
        assert e.name == f"{i + 1:03d}.png"
    # Pixels: 16-bit, the corner texel saturated; intensity divides in observe, not read_image.
    e = cap.entries[2]
    rgb, valid = read_image(cap, e)
    raw = (ramp(H, W, scale=0.5) * 65535).astype(np.uint16)
    np.testing.assert_allclose(rgb[1:, 1:], raw[1:, 1:] / 65535.0, rtol=1e-6)
    assert not valid[0, 0].any() and valid.sum() == valid.size - 3
    ob = observe(cap, e, rgb, valid)
    k = 2 * W + 3
    np.testing.assert_allclose(ob.f_r[k], rgb[2, 3] / (np.array([3.0, 2.0, 3.0]) * e.light.vec[2]), rtol=1e-5)
    assert ob.conf[0].sum() == 0                   # outside mask and saturated
    assert listing(tmp_path) == before


def test_diligent_errors(tmp_path):
    d = write_diligent(tmp_path / "a", n=3, with_mask=False, with_gt=False)
    cap = load_capture(d)
    assert cap.mask.all() and "normals_gt" not in cap.extras
    (d / "light_directions.txt").write_text("0 0 1\n0.1 0.1 0.9\n")
    with pytest.raises(CaptureError, match=r"light_directions.txt: has 2 light directions but "
                                           r"filenames.txt lists 3 images"):
        load_capture(d)
    (d / "light_directions.txt").write_text("0 0 1\n0 0 0\n0 0.1 1\n")
    with pytest.raises(CaptureError) as ei:
        load_capture(d)
    assert "light_directions.txt, entry 1 (002.png): line 2" in str(ei.value)
    assert "not a finite non-zero" in str(ei.value)
    (d / "light_directions.txt").write_text("0 0 1\n0 0.1 1\n0 0.2 x\n")
    with pytest.raises(CaptureError, match="line 3: expected 3 numbers"):
        load_capture(d)
    (d / "light_directions.txt").write_text("0 0 1\n0 0.1 1\n0 0.2 1\n")
    (d / "002.png").unlink()
    with pytest.raises(CaptureError, match=r"002.png, entry 1 \(002.png\): image file not found"):
        load_capture(d)


def _write_lp(folder, lines, n=None):
    folder.mkdir(parents=True, exist_ok=True)
    body = "\n".join(lines)
    (folder / "scan.lp").write_text(f"{len(lines) if n is None else n}\n{body}\n")
    return folder / "scan.lp"


def test_rti_lp(tmp_path):
    d = tmp_path / "rti"
    for i in range(3):
        write_oiio(d / f"img_{i}.jpg", np.full((H, W, 3), 40 + 50 * i, np.uint8))
    lp = _write_lp(d, ["img_0.jpg 0.1 0.2 0.9", "img_1.jpg -0.5 0 0.5",
                       "C:\\captures\\day1\\img_2.jpg 0 0 3"])
    before = listing(tmp_path)
    for path in (lp, d):
        cap = load_capture(path)
        assert cap.layout == "rti-lp" and cap.n_images == 3 and cap.path == lp.absolute()
        np.testing.assert_allclose(cap.entries[0].light.vec, np.array([0.1, 0.2, 0.9]) / np.sqrt(0.86))
        np.testing.assert_allclose(cap.entries[2].light.vec, [0, 0, 1])
        assert cap.entries[2].file == (d / "img_2.jpg").resolve()       # absolute name -> beside .lp
        assert all(e.view.vec.tolist() == [0, 0, 1] and e.intensity.tolist() == [1, 1, 1]
                   for e in cap.entries)
        rgb, valid = read_image(cap, cap.entries[1])
        np.testing.assert_allclose(rgb, 90 / 255.0, atol=2 / 255)
    assert listing(tmp_path) == before


def test_rti_lp_errors(tmp_path):
    d = tmp_path / "rti"
    write_oiio(d / "a.png", np.zeros((H, W), np.uint8))
    lp = _write_lp(d, ["a.png 0 0 1", "a.png 0 0 1"], n=3)
    with pytest.raises(CaptureError, match="announces 3 images but 2 follow"):
        load_capture(lp)
    lp = _write_lp(d, ["a.png 0 0 1", "a.png 0.5 0 -0.5"])
    with pytest.raises(CaptureError) as ei:
        load_capture(lp)
    assert "scan.lp, entry 1 (a.png)" in str(ei.value) and "below the sample plane" in str(ei.value)
    lp = _write_lp(d, ["../a.png 0 0 1"])
    with pytest.raises(CaptureError, match="escapes the capture folder"):
        load_capture(lp)
    (d / "scan.lp").write_text("three\na.png 0 0 1\n")
    with pytest.raises(CaptureError, match="line 1: expected the image count"):
        load_capture(lp)


def test_capture_hash(tmp_path):
    d = write_capture(tmp_path / "cap")
    cap = load_capture(d)
    h1 = capture_hash(cap)
    assert len(h1) == 64 and h1 == capture_hash(load_capture(d))
    c1 = capture_hash(cap, contents=True)
    # Touching an image changes the fast hash but not the content hash.
    f = cap.entries[0].file
    st = f.stat()
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 10_000_000))
    assert capture_hash(cap) != h1
    assert capture_hash(cap, contents=True) == c1
    # Editing the manifest changes both.
    doc = json.loads((d / "capture.json").read_text())
    doc["images"][0]["exposure"] = 2.0
    (d / "capture.json").write_text(json.dumps(doc))
    cap2 = load_capture(d)
    assert capture_hash(cap2, contents=True) != c1
    dl = write_diligent(tmp_path / "dl", n=2)
    assert capture_hash(load_capture(dl)) != capture_hash(cap2)
