"""Edits carry over (issue 12, item 3), in real Blender (bpy 5.0.1, Cycles CPU).

A tiny synthetic capture is decomposed and fitted (pbr/) by the CLI, imported with
import_scene.ist (PBR); then, as a user would: weight map K is painted to 1 (the others to
0) in a square (Image.pixels.foreach_set), the diffuse curves s(theta_d) of basis J (s_0
and s_1, levels.curves_d) are bent (their points scaled by BEND), and ist.update_pbr runs
(synchronously, as in background mode). Checked: (a) the tree it read back equals the
original exactly except where edited; (b) the PBR render in the square moved to basis K's
Principled fit, and basis J's fitted base colour rose with the bend. Renders as tests/test_pbr_blender.py.
"""

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "tests"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from ist_addon.istfile import load_tree  # noqa: E402
from ist_addon.pbr import Principled, eval_principled  # noqa: E402
from ist_addon.pbr.texels import blend_maps  # noqa: E402
from ist_addon.purity import term_gains  # noqa: E402
from test_nodes_render import LIGHTS, rel_rms  # noqa: E402
from test_nodes_render import aim_light as _aim  # noqa: E402
from test_nodes_render import render_still as _render  # noqa: E402

pytestmark = pytest.mark.blender
K, J, BEND = 2, 0, 1.5
SQ = (slice(2, 6), slice(2, 6))         # the painted square, rows and columns (row 0 on top)


def _cli(*args, timeout=180):
    p = subprocess.run([sys.executable, "-m", "ist_addon", *map(str, args)], cwd=ROOT,
                       capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, p.stdout + p.stderr
    return p.stdout


@pytest.fixture(scope="module")
def edited(tmp_path_factory):
    work = tmp_path_factory.mktemp("edits")
    _cli("synth", "--preset", "demo", "--size", "12", "--images", "30", "--out", work / "cap", "--quiet")
    _cli("decompose", work / "cap", "-o", work / "a.ist", "--terms", "3", timeout=300)
    if not (work / "a.ist" / "pbr").is_dir():        # decompose fits it (unless --no-pbr)
        _cli("pbr", work / "a.ist")
    cmd = [sys.executable, str(Path(__file__).resolve()), str(work)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads((work / "result.json").read_text()), np.load(work / "renders.npz"), work


def test_read_back_tree_equals_original_except_edits(edited):
    res, _, work = edited
    a, b = load_tree(work / "a.ist"), load_tree(res["edited"])
    g = term_gains(a.weights, a.mask)
    inside = np.zeros(a.shape, bool)
    inside[SQ] = True
    for t in range(a.n_terms):
        assert np.array_equal(a.weights[t][~inside], b.weights[t][~inside]), t
        want = np.float32(g[t][0]) if t == K else 0.0
        assert np.allclose(b.weights[t][inside], want, rtol=1e-6), t
    n_same = 0
    for t, (ba, bb) in enumerate(zip(a.bases, b.bases)):
        for l, (ta, tb) in enumerate(zip(ba.terms, bb.terms)):
            for i, (la, lb) in enumerate(zip(ta.leaves, tb.leaves)):
                if t == J and ba.terms[l].kind == "diffuse" and la.role == "s_theta_d":
                    err = np.max(np.abs(lb.values - BEND * la.values)) / np.max(np.abs(la.values))
                    print(f"bent curve basis {J} {la.role}: |read back - {BEND} x original| "
                          f"max {err:.2e} of its largest value")
                    assert err < 1e-5
                else:
                    assert np.array_equal(la.values, lb.values), (t, l, i, la.role)
                    n_same += 1
    for t in range(a.n_terms):      # the table follows the edit (ist_addon/edits.py) only for J
        same = np.array_equal(a.bases[t].tabular.values, b.bases[t].tabular.values)
        assert same == (t != J), t
    print(f"read back: {n_same} untouched leaves bit-identical; weights identical outside "
          f"the {inside.sum()} painted texels")
    assert (b.weights.shape, b.level) == (a.weights.shape, a.level)


def _basis_reference(doc, k, gain, K_, C, wi, E):
    """PBR radiance of a texel holding only basis k at its purest level (w = g_k)."""
    fits = [SimpleNamespace(params=b["params"], gain=b.get("gain")) for b in doc["bases"]]
    w = np.zeros((K_, 1, 1, C))
    w[k] = gain
    maps = blend_maps(w, fits, tuple(doc["maps"]))
    P = Principled(distribution=doc["distribution"], **doc.get("fixed", {}), **maps)
    return (eval_principled(P, np.array(wi, float)[None, None], np.array([[[0, 0, 1.0]]]))
            * E)[0, 0]


def test_pbr_follows_the_painted_weights_and_the_bent_curve(edited):
    res, r, work = edited
    a = load_tree(work / "a.ist")
    old = json.loads((work / "a.ist" / "pbr" / "params.json").read_text())
    new = json.loads((Path(res["edited"]) / "pbr" / "params.json").read_text())
    g = term_gains(a.weights, a.mask)[K]
    ref = _basis_reference(new, K, g, a.n_terms, a.weights.shape[-1], res["wi"], res["E"])
    before, after = r["before"][SQ], r["after"][SQ]
    d0, d1 = rel_rms(before, np.broadcast_to(ref, before.shape)), rel_rms(after, np.broadcast_to(ref, after.shape))
    outside = np.ones(a.shape, bool)
    outside[SQ] = False
    print(f"painted square vs basis {K}'s Principled fit: relative RMS {d0:.3f} before, "
          f"{d1:.4f} after Update PBR; images reloaded {res['reloaded']}")
    assert d1 < 0.02 and d0 > 5 * d1
    bc0 = np.array(old["bases"][J]["params"]["base_color"])
    bc1 = np.array(new["bases"][J]["params"]["base_color"])
    print(f"basis {J} base colour {np.round(bc0, 3).tolist()} -> {np.round(bc1, 3).tolist()} "
          f"after its diffuse curve x{BEND}")
    assert np.all(bc1 > bc0 * 1.2)
    # other bases keep their fit: each is fitted at its purest texels' scale (its gain),
    # and painting the square moves those texels a little, so compare base colour / gain
    for k in range(a.n_terms):
        if k != J:
            ob, nb = old["bases"][k], new["bases"][k]
            assert np.allclose(np.array(ob["params"]["base_color"]) / ob.get("gain", 1.0),
                               np.array(nb["params"]["base_color"]) / nb.get("gain", 1.0),
                               rtol=1e-3, atol=1e-6), (k, ob.get("gain"), nb.get("gain"))
    assert res["edited_kept"] == res["edited"]


# ------------------------------------------------------------------ Blender side (script)

from test_pbr_blender import _camera  # noqa: E402  (orthographic, straight down)


def _register():
    """The add-on from this checkout, under a package name of its own."""
    import importlib
    import os
    import tempfile
    import bpy
    link = Path(tempfile.mkdtemp(prefix="ist-edits-addon-")) / "ist_edits_addon"
    os.symlink(ROOT, link)
    sys.path.insert(0, str(link.parent))
    addon = importlib.import_module("ist_edits_addon")
    bpy.context.preferences.addons.new().module = "ist_edits_addon"
    addon.register()


def _scenario(work):
    import bpy
    from node_groups.scene import linear_render_settings
    bpy.ops.wm.read_factory_settings(use_empty=True)
    _register()
    scene = linear_render_settings(bpy.context.scene)
    assert bpy.ops.import_scene.ist(filepath=str(work / "a.ist"), shading="PBR") == {"FINISHED"}
    mat = bpy.context.active_object.active_material
    tree = load_tree(work / "a.ist")
    _camera(scene, tree)
    res = _aim(bpy.data.objects["IST Key Light"], LIGHTS[1])
    out = {"before": _render(work / "before.exr")}
    nt = mat.node_tree
    H, W = tree.shape
    for t in range(tree.n_terms):                   # paint: K to 1, the others to 0
        img = nt.nodes[f"IST Weight {t}"].image
        px = np.empty(W * H * 4, np.float32)
        img.pixels.foreach_get(px)
        px = px.reshape(H, W, 4)[::-1]               # row 0 on top
        px[SQ[0], SQ[1], :3] = 1.0 if t == K else 0.0
        img.pixels.foreach_set(np.ascontiguousarray(px[::-1]).ravel())
    group = nt.nodes[f"IST Basis {J}"].node_tree   # bend: basis J's diffuse s(theta_d)
    diffuse = [l for l, term in enumerate(tree.bases[J].terms) if term.kind == "diffuse"]
    for l in diffuse:                               # its curves: s_0 and s_1 (levels.curves_d)
        node = next(n for n in group.nodes if n.name.endswith(f" L{l}.0 s_theta_d"))
        for ch in range(3):
            for p in node.mapping.curves[ch].points:
                p.location = (p.location[0], p.location[1] * BEND)
        node.mapping.update()
    assert bpy.ops.ist.update_pbr() == {"FINISHED"}
    res["edited"] = mat["ist_edited_tree"]
    res["reloaded"] = sorted(n.name[len("IST PBR "):] for n in nt.nodes
                             if n.name.startswith("IST PBR ") and n.type == "TEX_IMAGE")
    out["after"] = _render(work / "after.exr")
    assert bpy.ops.ist.update_pbr() == {"FINISHED"}  # again: the same edited tree, replaced
    res["edited_kept"] = mat["ist_edited_tree"]
    (work / "result.json").write_text(json.dumps(res))
    np.savez(work / "renders.npz", **out)


if __name__ == "__main__":
    _scenario(Path(sys.argv[1]))
