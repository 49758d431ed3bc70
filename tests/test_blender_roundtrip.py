"""A decomposed tree rendered by Cycles matches the numpy relight of the same .ist.

a 24x24, 300-image synthetic card capture -> decompose (K=4, 1D curves) -> node tree (tools/render_tree.py,
real bpy 5.0.1, Cycles CPU, denoising off) rendered under 3 light directions that are
not in the capture, orthographic camera straight down so pixels are texels. Gate:
relative RMS <= 2% against ist_addon.relight.relight; the figure against the synthetic
ground truth (the analytic materials and masks) is printed beside it.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from ist_addon.capture import load_capture
from ist_addon.decompose import Options, decompose
from ist_addon.imageio import read_pixels
from ist_addon.istfile import load_tree, save_tree
from ist_addon.model import Emitter
from ist_addon.relight import relight
from ist_addon.synth import make_capture

ROOT = Path(__file__).resolve().parents[1]
LIGHTS = [[0.42, -0.21, 0.88], [-0.55, 0.35, 0.76], [0.1, 0.62, 0.78]]


def _truth(cap_dir, wi, shape):
    """Radiance of the analytic materials mixed by the true masks, view +z, E = 1."""
    from ist_addon.synth.brdf import eval_material
    mats = json.loads((cap_dir / "truth" / "materials.json").read_text())["materials"]
    masks = [read_pixels(p).rgb[..., 0] for p in sorted((cap_dir / "truth" / "masks").glob("*.exr"))]
    H, W = shape
    wi_n = np.broadcast_to(np.asarray(wi) / np.linalg.norm(wi), (H * W, 3))
    wo = np.broadcast_to([0.0, 0.0, 1.0], (H * W, 3))
    f = sum(m.reshape(-1, 1) * eval_material(mat, wi_n, wo) for m, mat in zip(masks, mats))
    return (f * wi_n[:, 2:3]).reshape(H, W, 3)


def _rel(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2) / np.mean(b ** 2)))


def test_cycles_render_of_a_decomposed_tree_matches_relight(tmp_path, capsys):
    cap_dir = make_capture(tmp_path / "cap", preset="demo", size=(24, 24), n_images=300, seed=7)
    tree = decompose(load_capture(cap_dir), Options(terms=4))
    save_tree(tree, tmp_path / "t.ist")
    tree = load_tree(tmp_path / "t.ist")
    args = [sys.executable, str(ROOT / "tools" / "render_tree.py"), str(tmp_path / "t.ist"),
            "--out", str(tmp_path / "r"), "--blend", str(tmp_path / "scene.blend"),
            "--png", str(tmp_path / "preview.png")]
    for wi in LIGHTS:
        args += ["--light", *map(str, wi)]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert (tmp_path / "scene.blend").is_file() and (tmp_path / "preview.png").is_file()
    view = Emitter("distant", np.array([0.0, 0.0, 1.0]))
    lines = []
    for i, rec in enumerate(summary["lights"]):
        got = read_pixels(rec["file"]).rgb
        want = relight(tree, Emitter("distant", np.array(rec["wi"])), view, [rec["E"]] * 3)
        r = _rel(got, want)
        t = _rel(got, _truth(cap_dir, rec["wi"], tree.shape) * rec["E"])
        lines.append(f"light {i} wi={np.round(rec['wi'], 3).tolist()}: rel RMS vs relight {100 * r:.3f}%, "
                     f"vs ground truth {100 * t:.1f}%")
        assert r <= 0.02
    with capsys.disabled():
        print("\n[blender round trip] " + "\n[blender round trip] ".join(lines))
