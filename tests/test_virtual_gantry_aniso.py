"""tools/virtual_gantry.py --sample aniso4 (issue 15, section 1): two woods, a lacquer and a
brushed-aluminium inlay (Principled BSDF, Metallic 1, Anisotropic 0.8) whose Tangent
input swirls. Real Cycles renders, 8 x 8 texels, 2 shots whose half vectors tilt 15
degrees from the normal along +x and along +y (the same pair turned by 90 degrees).

- truth/: 4 masks summing to 1, unit in-plane tangents circling the centre (the swirl
  formula, computed here independently), flat normals, the materials;
- the inlay's highlight follows its tangent: on a flat plane under distant light and
  view an isotropic BRDF gives the two shots the same radiance (the default sample's
  brass, rendered with the same shots, checks that), while on the inlay the ratio of
  the two shots swings with the tangent angle psi (Cycles' anisotropic GGX is wider
  along the tangent, so the +x tilt is brighter where psi is near 0: log ratio ~ cos 2 psi).
"""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from blender_driver import NEEDS_BPY, run_tool  # noqa: E402
from ist_addon.acquire.plan import save_plan  # noqa: E402
from ist_addon.imageio import read_pixels  # noqa: E402

pytestmark = NEEDS_BPY
SIZE = 8
PURE = 0.9


def _dir(zenith, azimuth):
    z, a = math.radians(zenith), math.radians(azimuth)
    return [math.sin(z) * math.cos(a), math.sin(z) * math.sin(a), math.cos(z)]


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    base = tmp_path_factory.mktemp("aniso")
    shots = [{"light": _dir(40, az), "view": _dir(10, az + 180)} for az in (0, 90)]
    save_plan({"format": "ist-plan", "version": 1, "shots": shots}, base / "plan.json")
    out = {}
    for sample in ("aniso4", "default"):
        proc = run_tool("virtual_gantry.py", "--plan", base / "plan.json", "--out", base / sample,
                        "--size", SIZE, "--samples", 1, "--sample", sample, "--quiet", timeout=120)
        assert proc.returncode == 0, proc.stderr[-3000:]
        out[sample] = base / sample
    return out


def _masks(cap, n):
    return np.stack([read_pixels(cap / "truth" / "masks" / f"{k:02d}.exr").rgb[..., 0]
                     for k in range(n)]).astype(np.float64)


def _shots(cap):
    return [read_pixels(cap / "images" / f"{i:04d}.exr").rgb.astype(np.float64).mean(-1)
            for i in range(2)]


def test_aniso4_truth_files(renders):
    cap = renders["aniso4"]
    w = _masks(cap, 4)
    assert not (cap / "truth" / "masks" / "04.exr").exists()
    assert np.allclose(w.sum(axis=0), 1.0, atol=1e-5) and (w.max(axis=(1, 2)) > 0.9).all()
    mats = json.loads((cap / "truth" / "materials.json").read_text())
    assert [m["name"] for m in mats["materials"]][-1] == "brushed aluminium"
    inlay = mats["materials"][3]
    assert inlay["Anisotropic"] > 0 and inlay["Metallic"] == 1.0
    assert all("Anisotropic" not in m for m in mats["materials"][:3])
    t = read_pixels(cap / "truth" / "tangents.exr").rgb.astype(np.float64)
    n = read_pixels(cap / "truth" / "normals.exr").rgb
    assert t.shape == (SIZE, SIZE, 3) and np.allclose(n, [0, 0, 1])
    assert np.allclose(np.linalg.norm(t, axis=-1), 1, atol=1e-5) and np.abs(t[..., 2]).max() < 1e-6
    # circles about the centre, turned by swirl_turns * 2 pi * radius (sample frame: +y up)
    y, x = np.mgrid[0:SIZE, 0:SIZE] + 0.5
    x, y = x / SIZE - 0.5, 0.5 - y / SIZE
    a = np.arctan2(y, x) + np.pi / 2 + mats["swirl_turns"] * 2 * np.pi * np.hypot(x, y)
    assert mats["swirl_turns"] > 0
    assert np.allclose(t[..., 0], np.cos(a), atol=1e-5) and np.allclose(t[..., 1], np.sin(a), atol=1e-5)


def test_aniso4_highlight_follows_the_tangent_unlike_an_isotropic_metal(renders):
    a, b = _shots(renders["aniso4"])
    pure = _masks(renders["aniso4"], 4)[3] >= PURE
    assert pure.sum() >= 6
    t = read_pixels(renders["aniso4"] / "truth" / "tangents.exr").rgb
    psi = np.arctan2(t[..., 1], t[..., 0])[pure]
    ratio = np.log(a[pure] / b[pure])
    assert np.corrcoef(ratio, np.cos(2 * psi))[0, 1] > 0.8
    assert ratio.max() - ratio.min() > math.log(3.0)       # the highlight moves a lot

    a, b = _shots(renders["default"])
    brass = _masks(renders["default"], 3)[2] >= PURE         # the default sample's metal
    assert brass.sum() >= 3
    assert np.abs(np.log(a[brass] / b[brass])).max() < 0.02
