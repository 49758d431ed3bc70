"""`python -m ist_addon export TREE.ist --gltf OUT.glb` (issue 12, item 4, "glTF round trip").

(a) numpy: the .glb parses back with pygltflib, is one binary buffer with every image
    embedded, the plane has the sample's size and the Blender import's UVs, and every
    texture decodes to the pbr/ maps within 16-bit rounding (base colour and the specular
    colour through sRGB).
(b) Blender (bpy 5.0.1, Cycles CPU, a sun, the orthographic texel camera of
    tests/test_nodes_render.py): Blender's own glTF importer reads the .glb; its render
    matches the extension's PBR material (node_groups/pbr.py) built from the same tree
    under the same sun within 3% relative RMS. The same for Blender's own exporter
    (export_scene.gltf of the PBR material, the add-on's hook enabled) re-imported.
The tree has every map the fit can write (tests/test_pbr_blender.write_all_maps: random
per texel, coat and anisotropy included) and normal and tangent maps.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "tests"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from ist_addon.imageio import linear_to_srgb, read_pixels  # noqa: E402
from ist_addon.istfile import load_tree, save_tree  # noqa: E402
from ist_addon.pbr.store import load_pbr  # noqa: E402
from test_nodes_render import LIGHTS, make_tree, rel_rms  # noqa: E402
from test_pbr_blender import write_all_maps  # noqa: E402

pygltflib = pytest.importorskip("pygltflib")
TOL = 0.03                  # the glTF round-trip goal
Q = 0.5 / 65535 + 1e-6      # 16-bit rounding (the textures are 16-bit PNGs)


def cli(*args):
    return subprocess.run([sys.executable, "-m", "ist_addon", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    work = tmp_path_factory.mktemp("gltf")
    tree = make_tree("1d", normals=True, rgb_weights=True)
    tree.size_m = (0.1, 0.1)
    save_tree(tree, work / "t.ist")
    tree = load_tree(work / "t.ist")
    write_all_maps(work / "t.ist", tree)
    p = cli("export", work / "t.ist", "--gltf", work / "ist.glb")
    assert p.returncode == 0, p.stderr
    return work, tree, load_pbr(work / "t.ist")


def _decode(g, tex_index):
    import OpenImageIO as oiio
    img = g.images[g.textures[tex_index].source]
    view = g.bufferViews[img.bufferView]
    data = g.binary_blob()[view.byteOffset:view.byteOffset + view.byteLength]
    assert img.mimeType == "image/png" and data[:8] == b"\x89PNG\r\n\x1a\n"
    f = Path(__import__("tempfile").mkdtemp()) / "t.png"
    f.write_bytes(data)
    cfg = oiio.ImageSpec()
    cfg.attribute("oiio:UnassociatedAlpha", 1)        # A is data (the specular level)
    return oiio.ImageBuf(str(f), 0, 0, cfg).get_pixels(oiio.UINT16).astype(np.float64) / 65535.0


def test_glb_parses_back_to_the_maps(exported):
    work, tree, pbr = exported
    g = pygltflib.GLTF2.load(str(work / "ist.glb"))
    assert len(g.buffers) == 1 and g.buffers[0].uri is None          # all embedded
    assert all(im.uri is None and im.bufferView is not None for im in g.images)
    doc = json.loads(g.gltf_to_json())
    m = doc["materials"][0]
    ext = m["extensions"]
    assert {"KHR_materials_specular", "KHR_materials_clearcoat",
            "KHR_materials_anisotropy"} == set(ext) == set(g.extensionsUsed)
    assert "emissiveTexture" not in m
    pmr = m["pbrMetallicRoughness"]
    maps = pbr.maps
    base = _decode(g, pmr["baseColorTexture"]["index"])
    mr = _decode(g, pmr["metallicRoughnessTexture"]["index"])
    nrm = _decode(g, m["normalTexture"]["index"])
    errs = {"base colour (sRGB)": np.abs(base - linear_to_srgb(maps["base_color"])).max(),
            "roughness (G)": np.abs(mr[..., 1] - maps["roughness"]).max(),
            "metallic (B)": np.abs(mr[..., 2] - maps["metallic"]).max(),
            "normal": np.abs(nrm - read_pixels(pbr.normal_map).rgb).max()}
    sp = ext["KHR_materials_specular"]
    s = _decode(g, sp["specularTexture"]["index"])
    level = 0.5 * sp["specularFactor"] * s[..., 3]          # Blender's importer reads this
    c = _decode(g, sp["specularColorTexture"]["index"])
    tint = np.array(sp["specularColorFactor"]) * (
        np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4))
    lv, tn = maps["specular_ior_level"], maps["specular_tint"]
    low = lv <= 0.5
    errs["specular level (A), level <= 0.5"] = np.abs(level - lv)[low].max()
    f0 = 2 * level[..., None] * tint
    errs["F0 / 0.08 = 2 level tint (relative)"] = (np.abs(f0 - 2 * lv[..., None] * tn)
                                                  / np.maximum(2 * lv[..., None] * tn, 0.05)).max()
    cc = _decode(g, ext["KHR_materials_clearcoat"]["clearcoatTexture"]["index"])
    errs["coat weight (R)"] = np.abs(cc[..., 0] - maps["coat_weight"]).max()
    errs["coat roughness (G)"] = np.abs(cc[..., 1] - maps["coat_roughness"]).max()
    an = _decode(g, ext["KHR_materials_anisotropy"]["anisotropyTexture"]["index"])
    errs["anisotropy strength (B)"] = np.abs(an[..., 2] - maps["anisotropic"]).max()
    from ist_addon.pbr.rotation import fold_rotation
    want = fold_rotation(maps["anisotropic_rotation"], tree.normals, tree.tangents) * 2 * np.pi
    got = np.arctan2(2 * an[..., 1] - 1, 2 * an[..., 0] - 1)
    d = np.mod(got - want + np.pi / 2, np.pi) - np.pi / 2          # the lobe's period is pi
    errs["anisotropy direction (rad)"] = np.abs(d).max()
    for k, v in errs.items():
        print(f"glb vs pbr/: {k}: max abs {v:.4f}")
    for k in ("base colour (sRGB)", "roughness (G)", "metallic (B)", "normal",
              "specular level (A), level <= 0.5", "coat weight (R)", "coat roughness (G)",
              "anisotropy strength (B)"):
        assert errs[k] <= Q, k
    assert errs["F0 / 0.08 = 2 level tint (relative)"] < 0.03
    assert errs["anisotropy direction (rad)"] < 2.5 / 65535 * np.pi


def test_plane_geometry_and_uvs(exported):
    work, tree, _ = exported
    g = pygltflib.GLTF2.load(str(work / "ist.glb"))
    prim = g.meshes[0].primitives[0]

    def acc(i, n):
        a = g.accessors[i]
        v = g.bufferViews[a.bufferView]
        dt = np.uint16 if a.componentType == 5123 else np.float32
        return np.frombuffer(g.binary_blob()[v.byteOffset:v.byteOffset + v.byteLength],
                             dt).reshape(a.count, n)
    pos, uv = acc(prim.attributes.POSITION, 3), acc(prim.attributes.TEXCOORD_0, 2)
    idx = acc(prim.indices, 1).ravel()
    assert np.allclose(np.ptp(pos, 0), [0.1, 0.0, 0.1]) and len(idx) == 6
    # Blender's importer: (x, y, z)_blender = (x, -z, y)_gltf, v_blender = 1 - v_gltf
    bx, by = pos[:, 0], -pos[:, 2]
    bu, bv = uv[:, 0], 1 - uv[:, 1]
    assert np.allclose(bu, bx / 0.1 + 0.5) and np.allclose(bv, by / 0.1 + 0.5)
    n = acc(prim.attributes.NORMAL, 3)
    assert np.allclose(n, [0, 1, 0])               # Blender's +z


def test_export_errors(exported, tmp_path):
    work, tree, _ = exported
    p = cli("export", work / "t.ist", "--gltf", work / "ist.glb")
    assert p.returncode == 2 and "exists; pass --force" in p.stderr
    p = cli("export", work / "t.ist", "--gltf", tmp_path / "x.gltf")
    assert p.returncode == 2 and "must be a .glb" in p.stderr
    save_tree(tree, tmp_path / "bare.ist")
    p = cli("export", tmp_path / "bare.ist", "--gltf", tmp_path / "x.glb")
    assert p.returncode == 2 and "no Principled fit" in p.stderr and not (tmp_path / "x.glb").exists()


@pytest.mark.blender
def test_blender_imports_and_renders_as_the_pbr_material(exported):
    pytest.importorskip("bpy")
    work, _, _ = exported
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), str(work)],
                          capture_output=True, text=True, timeout=500, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    r = np.load(work / "renders.npz")
    res = json.loads((work / "result.json").read_text())
    errs = {}
    for tag, what in (("ist", "ist export"), ("blender", "Blender's exporter")):
        errs[tag] = [rel_rms(r[f"{tag}{k}"], r[f"ext{k}"]) for k in range(len(LIGHTS))]
        print(f"glTF round trip ({what} -> Blender's importer) vs the PBR material: relative "
              f"RMS per light {', '.join(f'{e:.4f}' for e in errs[tag])}")
    # Both meet the 3% goal at every light. The ist export's 16-bit PNGs keep it within
    # 1% (0.15-0.33% measured); with 8-bit textures it was 3.2% at the light 7 degrees
    # off the normal (the roughness and normal steps near the mirror direction).
    assert max(errs["blender"]) <= TOL, errs["blender"]
    assert max(errs["ist"]) <= 0.01, errs["ist"]
    print("imported node sockets linked:", res["linked"])
    assert {"Base Color", "Metallic", "Roughness", "Normal", "Specular IOR Level",
            "Specular Tint", "Coat Weight", "Coat Roughness", "Anisotropic"} <= set(res["linked"])
    assert min(r["ext0"].mean(), r["ist0"].mean()) > 0


# ------------------------------------------------------------------ Blender side (script)

def _main(work):
    import bpy
    from test_pbr_blender import _aim, _register, _render
    from node_groups.build import build_material, build_plane
    from node_groups.pbr import add_pbr_branch
    from node_groups.scene import reference_scene
    work = Path(work)
    tree = load_tree(work / "t.ist")
    scene, light = reference_scene(tree)
    scene.cycles.light_sampling_threshold = 0.0
    mat = build_material(tree, "IST glTF", light=light)
    add_pbr_branch(mat, load_pbr(work / "t.ist"), shading="PBR", normals=tree.normals,
                   tangents=tree.tangents)
    plane = build_plane(tree, "IST Plane", material=mat)
    out, res = {}, {}

    def shoot(tag):
        for k, euler in enumerate(LIGHTS):
            _aim(light, euler)
            out[f"{tag}{k}"] = _render(work / f"{tag}{k}.exr")
    shoot("ext")
    _register()                                  # the add-on's glTF export hook
    for ob in bpy.context.view_layer.objects:
        ob.select_set(ob == plane)
    bpy.ops.export_scene.gltf(filepath=str(work / "blender.glb"), export_format="GLB",
                              use_selection=True)
    plane.hide_render = True
    for tag in ("ist", "blender"):
        before = set(bpy.data.objects)
        assert bpy.ops.import_scene.gltf(filepath=str(work / f"{tag}.glb")) == {"FINISHED"}
        new = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
        assert len(new) == 1, new
        shoot(tag)
        if tag == "ist":
            bsdf = next(n for n in new[0].active_material.node_tree.nodes
                        if n.bl_idname == "ShaderNodeBsdfPrincipled")
            res["linked"] = sorted(s.name for s in bsdf.inputs if s.is_linked)
        new[0].hide_render = True
    (work / "result.json").write_text(json.dumps(res))
    np.savez(work / "renders.npz", **out)


if __name__ == "__main__":
    _main(*sys.argv[1:])
