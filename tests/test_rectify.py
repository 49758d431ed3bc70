"""rectify end to end on the virtual rig (issue 14, items 5 and 7).

tools/virtual_gantry.py --raw photographs the procedural sample inside the printed frame
target with a perspective, distorted camera (16-bit PNG brackets of two exposures)
DISTANCE = 30 m away (a long lens: the target fills the frame); `rectify` registers them
on the target and resamples them onto 32 x 32 texels. The reference is the rectified
gantry's own capture of the same 6-shot plan (orthographic, one view direction) at
REF_FACTOR x the texels, each 32-grid texel the mean of its REF_FACTOR^2 reference texels:
rectify's texel is the mean radiance over the texel's area (resample.py's box filter),
the gantry's a sample at the texel centre, and the two differ by a blur of one texel
(~1.5% relative RMS). Both renders use the same 64 x 64 procedural masks. Away from a
2-texel border:
- registration: the texel centres projected through the measured pose and through the
  true pose (truth/poses.json) differ by at most 0.2 texel (measured: 0.03);
- radiance: relative RMS <= 2% on every shot (measured 0.3-0.9%). The camera is far so
  that its view direction varies by only +-0.1 degree over the sample (the reference has
  one direction; the narrow blue-glaze lobe of the three shots near the mirror direction
  shows the spread: +-0.5 degree at 6 m gave up to 3.7%, at 1.5 m up to 12%);
- decompose on both (the reference averaged onto the 32 grid): the weight maps correlate
  >= 0.99 (terms matched).
Also: a photo without the target is refused by name, and --skip-bad leaves it out.
"""

import importlib.util
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from ist_addon.capture import load_capture, read_image  # noqa: E402
from ist_addon.imageio import read_pixels, write_png  # noqa: E402

pytestmark = [pytest.mark.blender,
              pytest.mark.skipif(importlib.util.find_spec("bpy") is None,
                                 reason="needs the bpy module")]
GANTRY = ROOT / "tools" / "virtual_gantry.py"
TEXELS = 32
BORDER = 2
REF_FACTOR = 2            # reference texels per rectified texel, along each axis
DISTANCE = 30.0           # m, camera to sample centre


def _d(theta, phi):
    t, p = math.radians(theta), math.radians(phi)
    return [math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t)]


# (light, view); shots 1, 2, 3 are within 30 degrees of the mirror configuration.
SHOTS = [(_d(40, 20), _d(0, 0)), (_d(30, 200), _d(30, 0)), (_d(50, 120), _d(35, 270)),
         (_d(25, 300), _d(25, 135)), (_d(60, 45), _d(15, 60)), (_d(20, 90), _d(40, 180))]
NEAR_MIRROR = {1, 2, 3}


def _run(*args, timeout=600):
    r = subprocess.run([sys.executable, *map(str, args)], cwd=ROOT, capture_output=True,
                       text=True, timeout=timeout)
    return r


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rectify")
    plan = tmp / "plan.json"
    plan.write_text(json.dumps({"format": "ist-plan", "version": 1,
                                "shots": [{"light": l, "view": v} for l, v in SHOTS]}))
    for extra, out in (([], "ref_fine"), (["--raw", "--distance", DISTANCE], "raw")):
        r = _run(GANTRY, "--plan", plan, "--out", tmp / out, "--size", TEXELS * REF_FACTOR,
                 "--samples", 16, "--quiet", *extra)
        assert r.returncode == 0, r.stderr
    _box_capture(tmp / "ref_fine", tmp / "ref", REF_FACTOR)
    r = _run("-m", "ist_addon", "rectify", tmp / "raw", "-o", tmp / "rect", "--texels", TEXELS,
             "--progress", "json")
    assert r.returncode == 0, r.stderr
    assert "marker reprojection RMS" in r.stdout
    last = json.loads(r.stderr.strip().splitlines()[-1])
    assert last["fraction"] == 1.0
    return tmp


def _box_capture(src, dst, f):
    """The rectified capture `src` averaged over f x f texel blocks into `dst` (each texel
    the mean over its area, as rectify's box filter measures it)."""
    from ist_addon.imageio import write_exr
    cap = load_capture(src)
    (dst / "images").mkdir(parents=True)
    doc = json.loads((src / "capture.json").read_text())
    for e, d in zip(cap.entries, doc["images"]):
        a, valid = read_image(cap, e)
        assert valid.all()
        h, w = a.shape[0] // f, a.shape[1] // f
        write_exr(dst / d["file"], a.reshape(h, f, w, f, 3).mean(axis=(1, 3)))
    (dst / "capture.json").write_text(json.dumps(doc))


def test_raw_capture_is_what_a_camera_delivers(rig):
    doc = json.loads((rig / "raw" / "capture.json").read_text())
    assert doc["rectified"] is False and len(doc["images"]) == len(SHOTS)
    br = doc["images"][0]["bracket"]
    short, long_ = (read_pixels(rig / "raw" / b["file"]) for b in br)
    assert short.header.format == "uint16" and (short.header.width, short.header.height) == (480, 360)
    assert short.valid.all() and not long_.valid.all()          # the long exposure clips
    assert long_.valid.mean() > 0.3


def test_registration_within_a_fraction_of_a_texel(rig):
    from types import SimpleNamespace

    from ist_addon.photo.camera import load_camera
    from ist_addon.photo.resample import project, texel_points
    cam = load_camera(rig / "raw" / "camera.json")
    truth = json.loads((rig / "raw" / "truth" / "poses.json").read_text())["poses"]
    doc = json.loads((rig / "rect" / "capture.json").read_text())
    pts = texel_points(TEXELS, TEXELS, (0.1, 0.1))[0]
    worst = 0.0
    for t, e in zip(truth, doc["images"]):
        pt = project(pts, SimpleNamespace(rvec=np.array(t["rvec"]), tvec=np.array(t["tvec"])), cam)
        pe = project(pts, SimpleNamespace(rvec=np.array(e["rectify"]["rvec"]),
                                          tvec=np.array(e["rectify"]["tvec_m"])), cam)
        step = np.linalg.norm(pt[:, 1:] - pt[:, :-1], axis=-1).mean()     # px per texel
        worst = max(worst, float(np.linalg.norm(pt - pe, axis=-1).max() / step))
        assert e["rectify"]["reprojection_rms_px"] < 1.0
        assert abs(np.linalg.norm(e["view"]["position"]) - DISTANCE) < 0.05  # camera 30 m away
    assert worst <= 0.2, worst


def test_radiance_matches_the_rectified_gantry(rig):
    ref, rec = load_capture(rig / "ref"), load_capture(rig / "rect")
    assert rec.size_m == (0.1, 0.1) and (rec.width, rec.height) == (TEXELS, TEXELS)
    assert (ref.width, ref.height) == (TEXELS, TEXELS)
    b = BORDER
    for k, (er, ec) in enumerate(zip(ref.entries, rec.entries)):
        a, _ = read_image(ref, er)
        c, valid = read_image(rec, ec)
        assert valid.all()
        a, c = a[b:-b, b:-b], c[b:-b, b:-b]
        rel = float(np.sqrt(np.mean((a - c) ** 2)) / np.sqrt(np.mean(a ** 2)))
        assert rel <= 0.02, (k, k in NEAR_MIRROR, rel)
        conf = read_pixels(rig / "rect" / ec.name.replace("images/", "confidence/").replace(".tif", ".exr")).rgb
        assert 0.5 < conf.min() <= conf.max() <= 1.0


def _weights(tree):
    from ist_addon.istfile import load_tree
    w = np.asarray(load_tree(tree).weights, float)
    return w.reshape(w.shape[0], -1)


def test_decompose_weights_agree(rig):
    for c in ("ref", "rect"):       # the weights are all this compares: no Principled fit
        r = _run("-m", "ist_addon", "decompose", rig / c, "-o", rig / f"{c}.ist", "--terms", 3,
                 "--progress", "none", "--no-pbr")
        assert r.returncode == 0, r.stderr
        assert not (rig / f"{c}.ist" / "pbr").exists()        # --no-pbr: no fit, and said so
        assert json.loads((rig / f"{c}.ist" / "tree.json").read_text())["options"]["pbr"] is False
    a, b = _weights(rig / "ref.ist"), _weights(rig / "rect.ist")
    corr = np.corrcoef(a, b)[:len(a), len(a):]
    from itertools import permutations
    best = max(permutations(range(len(a))), key=lambda p: sum(corr[i, j] for i, j in enumerate(p)))
    matched = [corr[i, j] for i, j in enumerate(best)]
    assert min(matched) >= 0.99, matched


def test_photo_without_target_is_refused_by_name(rig, tmp_path):
    raw = tmp_path / "raw"
    shutil.copytree(rig / "raw", raw)
    doc = json.loads((raw / "capture.json").read_text())
    for b in doc["images"][2]["bracket"]:
        write_png(raw / b["file"], np.full((360, 480, 3), 20000, np.uint16))
    r = _run("-m", "ist_addon", "rectify", raw, "-o", tmp_path / "out", "--texels", 8)
    assert r.returncode == 2
    assert "0002_a.png" in r.stderr and "target" in r.stderr and "--skip-bad" in r.stderr
    assert not (tmp_path / "out").exists()
    r = _run("-m", "ist_addon", "rectify", raw, "-o", tmp_path / "out", "--texels", 8, "--skip-bad")
    assert r.returncode == 0, r.stderr
    assert "left out entry 2" in r.stdout
    out = json.loads((tmp_path / "out" / "capture.json").read_text())
    assert [e["rectify"]["raw_entry"] for e in out["images"]] == [0, 1, 3, 4, 5]
