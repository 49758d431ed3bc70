"""A virtual gantry in Blender: render an ist-plan into a rectified ist-capture (issue 7, item 5).

    python tools/virtual_gantry.py --plan plan.json --out CAPTURE_DIR
        [--blend FILE --object NAME] [--size 64] [--samples 16] [--seed 0] [--force]
        [--sample {default,aniso4}] [--quiet] [--raw [--image W H] [--distance M]]

The sample is a plane: by default a procedural one built here (0.1 m x 0.1 m, three
Principled BSDF materials blended by two Mix Shader nodes whose factors are float mask
images made with numpy: smooth seeded noise -> softmax weights w0, w1, w2), or the object
--object of --blend (any material). --sample aniso4 (issue 15, section 1): four materials
instead (ANISO4: light wood, dark wood, clear lacquer, all isotropic, and a brushed-aluminium
inlay: Metallic 1, Anisotropic 0.8, whose Tangent input follows a swirling field: circles
about the centre, turned by up to half a turn towards the edge, from a float tangent
image), sharper masks (softmax sharpness 8), three Mix Shaders. The texel grid (W x H,
W = --size) follows the object's local bounding box in the "Sample frame" of
docs/capture-format.md: +x along columns, +y up, +z the object's local +z; for Blender's
default plane this is also its UV layout, texel (r, c) at UV ((c + 0.5)/W, 1 - (r + 0.5)/H).

For each shot: a Sun (angle 0, Strength = irradiance) whose local +Z points toward
shot["light"], and an orthographic camera 1 m from the plane centre along shot["view"],
looking along -view, framed on the projected plane. Cycles CPU, denoising off, box filter
0.01 px, no bounces, Standard view transform, black world, opaque film. The float render
is rectified onto the texel grid: texel centres are projected with
bpy_extras.object_utils.world_to_camera_view (exact for an orthographic camera: the map
is affine, so three points fix it) and the render is sampled bilinearly there. A Cycles
sun of Strength E on a surface without indirect light renders L = f_r E cos(theta_i),
which is the pixel model of docs/capture-format.md ("Pixel model"), so no conversion is applied.

Output (written to a hidden sibling folder, put in place at the end by atomic.replace_folder):
CAPTURE_DIR/capture.json (ist-capture v1, rectified, linear, images/NNNN.exr float32 RGB)
and, for the procedural sample, the ground truth CAPTURE_DIR/truth/masks/NN.exr (weight
of material NN at each texel; they sum to 1) and CAPTURE_DIR/truth/materials.json; for
aniso4 also truth/tangents.exr (the unit Tangent input at each texel, sample frame: the
wider lobe axis, alpha_x = Roughness^2 / sqrt(1 - 0.9 Anisotropic)) and truth/normals.exr
(flat +z), as ist_addon.synth writes them.
Prints a JSON summary on stdout and a progress line about every 10% of the shots on
stderr (--quiet: none).

Importable pieces (tools/roundtrip.py shoots a shade-tree plane with the same rig):
capture(plan, out, ...) is the whole command; Rig(scene, obj, W) holds the sun, the
camera and the texel grid of one plane, and Rig.shoot(shot, path) renders and rectifies
one shot; reset_scene(samples) is the render set-up; mask_weights / MATERIALS /
build_procedural make the default sample.
"""

import argparse
import json
import math
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SIZE_M = 0.1
# The procedural sample's materials (Principled BSDF inputs). Material k has weight mask k.
MATERIALS = [
    {"name": "terracotta", "Base Color": [0.80, 0.25, 0.10], "Roughness": 0.65,
     "Metallic": 0.0, "IOR": 1.5, "Specular IOR Level": 0.5},
    {"name": "blue glaze", "Base Color": [0.15, 0.35, 0.75], "Roughness": 0.2,
     "Metallic": 0.0, "IOR": 1.5, "Specular IOR Level": 0.5},
    {"name": "brass", "Base Color": [0.90, 0.75, 0.35], "Roughness": 0.35,
     "Metallic": 1.0, "IOR": 1.5, "Specular IOR Level": 0.5},
]
# --sample aniso4 (issue 15, section 1): three isotropic materials and an anisotropic
# conductor (Cycles' anisotropic GGX, not a Ward lobe) whose tangent swirls.
ANISO4 = [
    {"name": "light wood", "Base Color": [0.72, 0.50, 0.28], "Roughness": 0.6,
     "Metallic": 0.0, "IOR": 1.5, "Specular IOR Level": 0.5},
    {"name": "dark wood", "Base Color": [0.28, 0.14, 0.06], "Roughness": 0.5,
     "Metallic": 0.0, "IOR": 1.5, "Specular IOR Level": 0.5},
    {"name": "clear lacquer", "Base Color": [0.50, 0.36, 0.22], "Roughness": 0.12,
     "Metallic": 0.0, "IOR": 1.5, "Specular IOR Level": 0.5},
    {"name": "brushed aluminium", "Base Color": [0.91, 0.92, 0.92], "Roughness": 0.3,
     "Metallic": 1.0, "IOR": 1.5, "Specular IOR Level": 0.5, "Anisotropic": 0.8,
     "Anisotropic Rotation": 0.0, "Tangent": "tangents.exr"},
]
SAMPLES = {"default": (MATERIALS, 4.0), "aniso4": (ANISO4, 8.0)}   # materials, mask sharpness
SWIRL_TURNS = 0.5                 # aniso4: extra tangent rotation from centre to edge, turns


from ist_addon.errors import ISTError  # noqa: E402
from ist_addon.imageio import quiet_fd  # noqa: E402


class VirtualGantryError(ISTError):
    """The virtual gantry cannot run: the message says why."""


# ---------------------------------------------------------------- numpy parts (no bpy)

def texel_uv(W, H):
    """(H, W) arrays u, v of texel centres: u = (c + 0.5)/W, v = 1 - (r + 0.5)/H."""
    u = (np.arange(W) + 0.5) / W
    v = 1.0 - (np.arange(H) + 0.5) / H
    return np.meshgrid(u, v)


def mask_weights(W, H, n=3, seed=0, modes=6, sharpness=4.0):
    """(n, H, W) float32 softmax weights of n smooth seeded noise fields over the UV square.

    Each field is a sum of `modes` random low-frequency cosines (1 to 3 cycles per side),
    evaluated at texel centres, so the pattern does not depend on the resolution.
    """
    rng = np.random.default_rng(seed)
    u, v = texel_uv(W, H)
    fields = []
    for _ in range(n):
        f = np.zeros_like(u)
        for _ in range(modes):
            k = rng.uniform(1.0, 3.0) * 2 * math.pi
            a = rng.uniform(0, 2 * math.pi)
            f += rng.normal() * np.cos(k * (math.cos(a) * u + math.sin(a) * v)
                                       + rng.uniform(0, 2 * math.pi))
        fields.append(f / math.sqrt(modes))
    z = sharpness * np.stack(fields)
    z -= z.max(axis=0, keepdims=True)
    e = np.exp(z)
    return (e / e.sum(axis=0, keepdims=True)).astype(np.float32)


def bilinear(img, px, py):
    """Sample img (h, w, C) at continuous pixel coordinates (px right, py down; pixel
    (i, j) centre at (i, j)), clamping at the border."""
    h, w = img.shape[:2]
    px = np.clip(px, 0.0, w - 1.0)
    py = np.clip(py, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(px).astype(int), w - 2) if w > 1 else np.zeros(px.shape, int)
    y0 = np.minimum(np.floor(py).astype(int), h - 2) if h > 1 else np.zeros(py.shape, int)
    fx = (px - x0)[..., None]
    fy = (py - y0)[..., None]
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bot * fy


def read_plan(path):
    from ist_addon.acquire.plan import load_plan
    plan = load_plan(path)
    if len(plan.shots) == 0:
        raise VirtualGantryError(f"{path}: the plan has no shots")
    return plan


# ---------------------------------------------------------------- Blender parts

def reset_scene(samples):
    import bpy
    from node_groups.scene import linear_render_settings
    scene = linear_render_settings(bpy.context.scene, samples)
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    scene.render.image_settings.color_mode = "RGB"
    for ob in scene.objects:                # the gantry's light is the only light
        if ob.type == "LIGHT":
            ob.hide_render = True
    return scene


def float_image(name, data):
    """A float, Non-Color Blender image holding data (H, W) or (H, W, 3) (row 0 = top), packed."""
    import bpy
    H, W = data.shape[:2]
    img = bpy.data.images.new(name, W, H, alpha=False, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    rgba = np.ones((H, W, 4), np.float32)
    rgba[..., :3] = (data if data.ndim == 3 else data[..., None])[::-1]   # Blender: rows bottom-up
    img.pixels.foreach_set(rgba.ravel())
    img.update()
    img.pack()
    return img


def mix_factors(w):
    """Factors of the Mix Shader chain Mix(..Mix(Mix(M0, M1, f1), M2, f2).., Mn, fn) that
    blends materials with weights w (n, H, W) (sum 1): f_j = w_j / (w_0 + .. + w_j), the
    last one w_n itself."""
    facs = [w[j] / np.maximum(w[:j + 1].sum(axis=0), 1e-12) for j in range(1, len(w) - 1)]
    return facs + [w[-1]]


def swirl_field(W, H):
    """(H, W, 3) float32 unit tangents of the aniso4 inlay (sample frame, in the plane)."""
    from ist_addon.synth.masks import swirl_tangents
    flat = np.zeros((H, W, 3), np.float32)
    flat[..., 2] = 1.0
    return swirl_tangents(flat, turns=SWIRL_TURNS)


def tangent_input(nt, texco, tangents):
    """A node socket giving the world tangent of `tangents` (H, W, 3) at each UV: a float
    image holding 0.5 + 0.5 t, decoded by a Vector Math multiply-add (2 x - 1). The
    procedural plane's object frame is the world frame, so no transform is needed."""
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = float_image("IST Tangent", 0.5 + 0.5 * tangents)
    tex.interpolation, tex.extension = "Linear", "EXTEND"
    nt.links.new(texco.outputs["UV"], tex.inputs["Vector"])
    dec = nt.nodes.new("ShaderNodeVectorMath")
    dec.operation = "MULTIPLY_ADD"
    dec.inputs[1].default_value = (2.0, 2.0, 2.0)
    dec.inputs[2].default_value = (-1.0, -1.0, -1.0)
    nt.links.new(tex.outputs["Color"], dec.inputs[0])
    return dec.outputs["Vector"]


def build_procedural(W, H, seed, sample="default"):
    """The procedural sample `sample` (SAMPLES): returns (plane object, truth dict with
    'weights', 'materials' and, for aniso4, 'tangents')."""
    import bpy
    if sample not in SAMPLES:
        raise VirtualGantryError(f"--sample must be one of {sorted(SAMPLES)}, got {sample!r}")
    materials, sharpness = SAMPLES[sample]
    w = mask_weights(W, H, n=len(materials), seed=seed, sharpness=sharpness)
    tangents = swirl_field(W, H) if sample == "aniso4" else None
    mesh = bpy.data.meshes.new("IST Sample")
    s = SIZE_M / 2
    mesh.from_pydata([(-s, -s, 0), (s, -s, 0), (s, s, 0), (-s, s, 0)], [], [(0, 1, 2, 3)])
    uv = mesh.uv_layers.new(name="UVMap")
    for loop, (a, b) in zip(mesh.loops, [(0, 0), (1, 0), (1, 1), (0, 1)]):
        uv.data[loop.index].uv = (a, b)
    mesh.update()
    obj = bpy.data.objects.new("IST Sample", mesh)
    bpy.context.scene.collection.objects.link(obj)

    mat = bpy.data.materials.new("IST Sample Material")   # comes with a node tree in 5.0
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    texco = nt.nodes.new("ShaderNodeTexCoord")
    bsdfs = []
    for k, m in enumerate(materials):
        b = nt.nodes.new("ShaderNodeBsdfPrincipled")
        b.label = m["name"]
        b.inputs["Base Color"].default_value = (*m["Base Color"], 1.0)
        for key in ("Roughness", "Metallic", "IOR", "Specular IOR Level", "Anisotropic",
                    "Anisotropic Rotation"):
            if key in m:
                b.inputs[key].default_value = m[key]
        if "Tangent" in m:
            nt.links.new(tangent_input(nt, texco, tangents), b.inputs["Tangent"])
        bsdfs.append(b)
    mixes = []
    for j, fac in enumerate(mix_factors(w)):
        tex = nt.nodes.new("ShaderNodeTexImage")
        tex.image = float_image(f"IST Mask Fac {j + 1}", fac)
        tex.interpolation, tex.extension = "Linear", "EXTEND"
        nt.links.new(texco.outputs["UV"], tex.inputs["Vector"])
        mix = nt.nodes.new("ShaderNodeMixShader")
        nt.links.new(tex.outputs["Color"], mix.inputs["Fac"])
        mixes.append(mix)
    nt.links.new(bsdfs[0].outputs["BSDF"], mixes[0].inputs[1])
    for j, mix in enumerate(mixes):
        nt.links.new(bsdfs[j + 1].outputs["BSDF"], mix.inputs[2])
        if j:
            nt.links.new(mixes[j - 1].outputs["Shader"], mix.inputs[1])
    nt.links.new(mixes[-1].outputs["Shader"], out.inputs["Surface"])
    mesh.materials.append(mat)
    blend = ("Mix Shader tree: Mix(Mix(M0, M1, w1/(w0+w1)), M2, w2); " if sample == "default" else
             "Mix Shader tree: Mix(Mix(Mix(M0, M1, w1/(w0+w1)), M2, w2/(w0+w1+w2)), M3, w3); ")
    truth = {"weights": w, "materials": {
        "format": "ist-virtual-truth", "version": 1, "shader": "Principled BSDF (Blender 5.0)",
        "blend": blend + "masks/NN.exr is w_NN on the texel grid (sum 1)",
        "seed": seed, "materials": materials}}
    if tangents is not None:
        truth["tangents"] = tangents
        truth["materials"].update({
            "sample": sample, "mask_sharpness": sharpness, "swirl_turns": SWIRL_TURNS,
            "tangents": "tangents.exr: the Tangent input of the anisotropic material (unit, "
                        "sample frame), its wider lobe axis: alpha_x = Roughness^2 / "
                        "sqrt(1 - 0.9 Anisotropic), alpha_y = Roughness^2 sqrt(1 - 0.9 Anisotropic)",
            "normals": "normals.exr: +z (flat)"})
    return obj, truth


def load_object(blend, name):
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(Path(blend).resolve()))
    obj = bpy.data.objects.get(name)
    if obj is None or obj.type != "MESH":
        found = sorted(o.name for o in bpy.data.objects if o.type == "MESH")
        raise VirtualGantryError(f"{blend}: no mesh object named {name!r} (meshes: {found})")
    if obj.name not in bpy.context.scene.objects:
        bpy.context.scene.collection.objects.link(obj)
    return obj


def sample_frame(obj):
    """(centre, R, size (sx, sy), local bbox min/max) of the object's texel frame in world
    coordinates; R's columns are the world directions of the sample frame's x, y, z."""
    M = np.array(obj.matrix_world)
    bb = np.array([tuple(c) for c in obj.bound_box])
    lo, hi = bb.min(axis=0), bb.max(axis=0)
    A = M[:3, :3]
    sx = float(np.linalg.norm(A[:, 0]) * (hi[0] - lo[0]))
    sy = float(np.linalg.norm(A[:, 1]) * (hi[1] - lo[1]))
    if not (sx > 0 and sy > 0):
        raise VirtualGantryError(f"object {obj.name!r} has no extent in its local x and y: not a plane")
    R = A / np.linalg.norm(A, axis=0)
    centre = M[:3, :3] @ ((lo + hi) / 2) + M[:3, 3]
    return centre, R, (sx, sy), lo, hi


def texel_world(obj, W, H):
    """(H, W, 3) world positions of texel centres."""
    M = np.array(obj.matrix_world)
    bb = np.array([tuple(c) for c in obj.bound_box])
    lo, hi = bb.min(axis=0), bb.max(axis=0)
    u, v = texel_uv(W, H)
    local = np.stack([lo[0] + u * (hi[0] - lo[0]), lo[1] + v * (hi[1] - lo[1]),
                      np.full_like(u, (lo[2] + hi[2]) / 2)], -1)
    return local @ M[:3, :3].T + M[:3, 3]


def make_rig(scene):
    import bpy
    sun = bpy.data.lights.new("IST Gantry Sun", "SUN")
    sun.angle = 0.0
    sun_obj = bpy.data.objects.new("IST Gantry Sun", sun)
    scene.collection.objects.link(sun_obj)
    cam = bpy.data.cameras.new("IST Gantry Camera")
    cam.type = "ORTHO"
    cam.clip_start, cam.clip_end = 0.01, 10.0
    cam.sensor_fit = "AUTO"
    cam_obj = bpy.data.objects.new("IST Gantry Camera", cam)
    scene.collection.objects.link(cam_obj)
    scene.camera = cam_obj
    return sun_obj, cam_obj


def set_shot(scene, sun_obj, cam_obj, shot, frame, texel_pitch):
    """Aim the sun and the camera for one shot; set the resolution and ortho scale."""
    import bpy
    from mathutils import Vector
    centre, R, (sx, sy), _, _ = frame
    wl = R @ np.asarray(shot.light, float)
    wv = R @ np.asarray(shot.view, float)
    wl, wv = wl / np.linalg.norm(wl), wv / np.linalg.norm(wv)
    sun_obj.rotation_mode = "QUATERNION"
    sun_obj.rotation_quaternion = Vector(wl).to_track_quat("Z", "Y")
    I = np.asarray(shot.light_intensity, float)
    peak = float(I.max())
    sun_obj.data.energy = peak
    sun_obj.data.color = tuple((I / peak).tolist()) if peak > 0 else (1.0, 1.0, 1.0)

    cam_obj.rotation_mode = "QUATERNION"
    cam_obj.rotation_quaternion = Vector(-wv).to_track_quat("-Z", "Y")
    cam_obj.location = Vector(centre + wv * 1.0)
    bpy.context.view_layer.update()
    # Frame the projected plane: camera-local extents of its corners.
    Mc = np.array(cam_obj.matrix_world)
    corners = np.array([centre + R[:, 0] * a * sx / 2 + R[:, 1] * b * sy / 2
                        for a in (-1, 1) for b in (-1, 1)])
    loc = (corners - Mc[:3, 3]) @ Mc[:3, :3]
    ex, ey = 2 * np.abs(loc[:, 0]).max(), 2 * np.abs(loc[:, 1]).max()
    # Pixel pitch: 3 pixels per texel along the foreshortened direction, so an edge
    # texel's centre (half a texel inside the plane) is >= 1.5 px > sqrt(2) px from the
    # plane's outline and its 4 bilinear neighbours never see the background.
    cos_o = max(float(np.dot(wv, R[:, 2])), 0.2)
    pitch = texel_pitch * cos_o / 3.0
    rx = int(math.ceil(ex / pitch)) + 4
    ry = int(math.ceil(ey / pitch)) + 4
    scene.render.resolution_x, scene.render.resolution_y = rx, ry
    cam_obj.data.ortho_scale = pitch * max(rx, ry)
    bpy.context.view_layer.update()
    return wl, wv


def camera_coords(scene, cam_obj, P):
    """Normalized camera coordinates (x right, y up, [0, 1] over the frame) of world points
    P (..., 3): the orthographic projection in float64 from the camera matrix, checked
    against bpy_extras.object_utils.world_to_camera_view at the first and last point."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector
    cam = cam_obj.data
    if cam.type != "ORTHO" or cam.shift_x or cam.shift_y:
        raise VirtualGantryError("the gantry camera must be orthographic without shift")
    rx, ry = scene.render.resolution_x, scene.render.resolution_y
    big = max(rx, ry)
    Minv = np.linalg.inv(np.array(cam_obj.matrix_world, dtype=np.float64))
    flat = P.reshape(-1, 3)
    loc = flat @ Minv[:3, :3].T + Minv[:3, 3]
    uv = np.stack([loc[:, 0] / (cam.ortho_scale * rx / big) + 0.5,
                   loc[:, 1] / (cam.ortho_scale * ry / big) + 0.5], -1)
    for i in (0, len(flat) - 1):
        direct = np.array(world_to_camera_view(scene, cam_obj, Vector(flat[i]))[:2])
        if np.abs(direct - uv[i]).max() > 1e-4:
            raise VirtualGantryError(f"camera projection disagrees with world_to_camera_view "
                                     f"({direct.tolist()} vs {uv[i].tolist()})")
    return uv.reshape(P.shape[:-1] + (2,))


def quiet_stdout():
    """Silence fd 1 (Blender prints "Saved: ..." for every render there); stderr stays."""
    return quiet_fd(sys.stdout)


def render_float(scene, path):
    import bpy
    from ist_addon.imageio import read_pixels
    scene.render.filepath = str(path)
    with quiet_stdout():
        bpy.ops.render.render(write_still=True)
    return read_pixels(path).rgb


def rectify(img, uv):
    """Bilinear samples of a render img (h, w, 3; row 0 top) at normalized camera coords."""
    h, w = img.shape[:2]
    px = uv[..., 0] * w - 0.5
    py = (1.0 - uv[..., 1]) * h - 0.5
    if (px.min() < -0.5 or py.min() < -0.5 or px.max() > w - 0.5 or py.max() > h - 0.5):
        raise VirtualGantryError("texel centres project outside the camera frame")
    return bilinear(img, px, py).astype(np.float32)


class Rig:
    """The gantry around one plane object of the current scene: a sun and an orthographic
    camera (make_rig), aimed per shot (set_shot), and the rectification of each render
    onto the plane's W x H texel grid (camera_coords + rectify).

    Anything with the same object frame (tools/roundtrip.py's shade-tree plane) is shot
    exactly as the capture was: same pixel pitch, framing, samples and resampling.
    """

    def __init__(self, scene, obj, W, H=None):
        self.scene = scene
        self.frame = sample_frame(obj)
        self.size_m = tuple(round(float(x), 6) for x in self.frame[2])   # micrometres
        sx, sy = self.size_m
        self.W = int(W)
        self.H = int(H) if H is not None else max(1, int(round(W * sy / sx)))
        self.points = texel_world(obj, self.W, self.H)
        self.pitch = min(sx / self.W, sy / self.H)
        self.sun, self.camera = make_rig(scene)

    def shoot(self, shot, render_path):
        """(H, W, 3) float32 rectified radiance for one plan shot; the raw render is
        written to render_path (an .exr)."""
        set_shot(self.scene, self.sun, self.camera, shot, self.frame, self.pitch)
        img = render_float(self.scene, render_path)
        return rectify(img, camera_coords(self.scene, self.camera, self.points))


def progress_line(tag, i, n, t0, every=0.1):
    """'tag: i/n shots, s' on stderr about every 10% of n."""
    step = max(1, int(round(n * every)))
    if i == n or i % step == 0:
        print(f"{tag}: {i}/{n} shots, {time.time() - t0:.1f} s", file=sys.stderr, flush=True)


# ---------------------------------------------------------------- main

def capture(plan, out, size=64, samples=16, seed=0, blend=None, object=None, force=False,
            progress=True, sample="default"):
    """Render the plan file `plan` into the capture folder `out` (see the module docstring);
    returns the summary dict. Resets Blender's current file. Raises VirtualGantryError
    (or the plan's AcquireError) before any rendering when an input is wrong."""
    from ist_addon.atomic import replace_folder, write_json
    from ist_addon.imageio import write_exr

    t0 = time.time()
    plan_obj = read_plan(plan)
    out = Path(out).expanduser().absolute()
    if out.exists() and not (out.is_dir() and not any(out.iterdir())) and not force:
        raise VirtualGantryError(f"{out} exists and is not empty (use --force to replace it)")
    if (blend is None) != (object is None):
        raise VirtualGantryError("--blend and --object go together")
    if size < 1:
        raise VirtualGantryError(f"--size must be >= 1, got {size}")
    if samples < 1:
        raise VirtualGantryError(f"--samples must be >= 1, got {samples}")
    if blend and not Path(blend).is_file():
        raise VirtualGantryError(f"{blend}: no such .blend file")
    if sample not in SAMPLES:
        raise VirtualGantryError(f"--sample must be one of {sorted(SAMPLES)}, got {sample!r}")
    if blend and sample != "default":
        raise VirtualGantryError("--sample is the procedural sample's; it does not go with --blend")
    out.parent.mkdir(parents=True, exist_ok=True)
    import bpy

    if blend:
        obj = load_object(blend, object)
        truth = None
    else:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        obj = None
    scene = reset_scene(samples)
    if obj is None:
        obj, truth = build_procedural(size, size, seed, sample)
    rig = Rig(scene, obj, size)
    if truth is not None and rig.H != rig.W:
        raise AssertionError("procedural sample is square")

    entries = []

    def build(tmp):
        (tmp / "images").mkdir()
        render_dir = tmp / ".renders"
        render_dir.mkdir()
        n = len(plan_obj.shots)
        for i, shot in enumerate(plan_obj.shots):
            texels = rig.shoot(shot, render_dir / f"{i:04d}.exr")
            rel = f"images/{i:04d}.exr"
            write_exr(tmp / rel, texels)
            entries.append({"file": rel,
                            "light": {"direction": [float(x) for x in shot.light]},
                            "light_intensity": [float(x) for x in shot.light_intensity],
                            "view": {"direction": [float(x) for x in shot.view]},
                            "exposure": 1.0})
            if progress:
                progress_line("virtual_gantry", i + 1, n, t0)
        shutil.rmtree(render_dir)
        if truth is not None:
            (tmp / "truth" / "masks").mkdir(parents=True)
            for k, wk in enumerate(truth["weights"]):
                write_exr(tmp / "truth" / "masks" / f"{k:02d}.exr", wk)
            if "tangents" in truth:
                write_exr(tmp / "truth" / "tangents.exr", truth["tangents"])
                flat = np.zeros_like(truth["tangents"])
                flat[..., 2] = 1.0
                write_exr(tmp / "truth" / "normals.exr", flat)
            write_json(tmp / "truth" / "materials.json", truth["materials"])
        manifest = {"format": "ist-capture", "version": 1,
                    "name": f"virtual gantry: {object or 'procedural sample'}"
                            + ("" if sample == "default" else f" {sample}"),
                    "rectified": True, "size_m": list(rig.size_m), "color_space": "linear",
                    "generator": {"tool": "tools/virtual_gantry.py", "plan": str(plan),
                                  "plan_sha256": plan_obj.sha256,
                                  "blend": blend, "object": object, "seed": seed,
                                  **({} if sample == "default" else {"sample": sample}),
                                  "samples": samples, "blender": bpy.app.version_string},
                    "images": entries}
        write_json(tmp / "capture.json", manifest)

    replace_folder(out, build, force=force)
    return {"capture": str(out / "capture.json"), "images": len(entries), "width": rig.W,
            "height": rig.H, "size_m": list(rig.size_m), "truth": truth is not None,
            "seconds": round(time.time() - t0, 2)}


def run(a):
    if a.raw:                                  # issue 14, item 7: tools/virtual_raw.py
        if a.sample != "default":
            raise VirtualGantryError("--raw shoots the default procedural sample; drop --sample")
        from virtual_raw import capture_raw
        return capture_raw(a.plan, a.out, size=a.size, image=a.image, distance=a.distance,
                           samples=a.samples, seed=a.seed, force=a.force, progress=not a.quiet)
    return capture(a.plan, a.out, size=a.size, samples=a.samples, seed=a.seed, blend=a.blend,
                   object=a.object, force=a.force, progress=not a.quiet, sample=a.sample)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", required=True, help="ist-plan v1 JSON")
    ap.add_argument("--out", required=True, help="capture folder to create")
    ap.add_argument("--blend", help=".blend holding the sample plane")
    ap.add_argument("--object", help="name of the plane object in --blend")
    ap.add_argument("--size", type=int, default=64, help="texels along x (default 64)")
    ap.add_argument("--samples", type=int, default=16, help="Cycles samples (default 16)")
    ap.add_argument("--seed", type=int, default=0, help="procedural masks seed")
    ap.add_argument("--sample", default="default", choices=sorted(SAMPLES),
                    help="procedural sample: default (3 isotropic materials) or aniso4 (two "
                         "woods, lacquer and a brushed-aluminium inlay whose tangent swirls)")
    ap.add_argument("--force", action="store_true", help="replace a non-empty --out")
    ap.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    ap.add_argument("--raw", action="store_true",
                    help="perspective, distorted 16-bit photos of the sample in the printed "
                         "target, as a raw capture for `rectify` (tools/virtual_raw.py)")
    ap.add_argument("--image", type=int, nargs=2, default=[480, 360], metavar=("W", "H"),
                    help="--raw: photo size in pixels (default 480 360)")
    ap.add_argument("--distance", type=float, default=1.5,
                    help="--raw: camera distance from the sample's centre, m (default 1.5)")
    a = ap.parse_args(argv)
    try:
        summary = run(a)
    except ISTError as exc:
        print(f"virtual_gantry: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
