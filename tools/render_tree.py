"""Render a shade tree in Blender (bpy 5.0.1, Cycles CPU), headless.

    python tools/render_tree.py TREE.ist --out DIR [--light X Y Z ...] [--blend F] [--png F]

Builds the tree's material on a plane of size_m (node_groups), an orthographic camera
looking straight down so that pixels map to texels, and the "IST Key Light" sun; for
each --light (unit vector toward the light) renders DIR/light_<i>.exr (linear, denoising
off, Standard view transform). --blend saves the scene with packed images; --png writes
a display-referred preview of the first light. Prints a JSON summary.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def setup_scene(tree, samples=1):
    from node_groups.build import build_material, build_plane
    from node_groups.scene import reference_scene
    scene, light = reference_scene(tree, samples)
    mat = build_material(tree, "IST Material", light=light, pack=True)
    build_plane(tree, "IST Plane", material=mat)
    return scene, light


def aim(light, wi):
    """Point the sun so that its direction toward the light is the unit vector wi."""
    import bpy
    from mathutils import Vector
    light.rotation_mode = "QUATERNION"
    light.rotation_quaternion = Vector(wi).normalized().to_track_quat("Z", "Y")
    bpy.context.view_layer.update()
    got = np.array(light.matrix_world)[:3, 2]
    return (got / np.linalg.norm(got)).tolist(), float(light.data.energy)


def render(path, fmt="OPEN_EXR"):
    import bpy
    scene = bpy.context.scene
    st = scene.render.image_settings
    st.file_format = fmt
    st.color_depth = "32" if fmt == "OPEN_EXR" else "8"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tree")
    ap.add_argument("--out", required=True)
    ap.add_argument("--light", nargs=3, type=float, action="append", metavar=("X", "Y", "Z"))
    ap.add_argument("--blend")
    ap.add_argument("--png")
    a = ap.parse_args(argv)
    from ist_addon.istfile import load_tree
    import bpy
    tree = load_tree(a.tree)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    scene, light = setup_scene(tree)
    lights = a.light or [[-0.35, 0.3, 0.89]]
    summary = {"lights": []}
    for i, wi in enumerate(lights):
        d, E = aim(light, wi)
        render(out / f"light_{i}.exr")
        summary["lights"].append({"wi": d, "E": E, "file": str(out / f"light_{i}.exr")})
    if a.png:
        aim(light, lights[0])
        scene.view_settings.view_transform = "Standard"
        render(Path(a.png).with_suffix(""), fmt="PNG")
        summary["png"] = str(Path(a.png).with_suffix(".png"))
    if a.blend:
        bpy.ops.wm.save_as_mainfile(filepath=str(Path(a.blend).resolve()))
        summary["blend"] = a.blend
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
