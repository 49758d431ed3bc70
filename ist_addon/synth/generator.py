"""Synthetic ist-capture v1 generator with ground truth (docs/capture-format.md, "Ground truth").

An SVBRDF S(u, v, wi, wo) = sum_t T_t(u, v) rho_t(wi, wo) (Tree 1, Section 3) with
analytic basis BRDFs (brdf.py), optional normal and tangent maps (Tree 3, Section 5),
is rendered under a plan of lights and cameras (plan.py) into rectified images:

    pixel = f_r(R wi, R wo) * E * max(0, n . wi)

R the per-texel frame (tangent, bitangent, normal), E = light_intensity (distant) or
I / r^2 (point light).  For a flat sample n = +z and this is exactly the pixel model of
docs/capture-format.md ("Pixel model"); with a normal map the cosine is the shading normal's, as a real
embossed surface would show, so the importer's f_r = pixel / (E cos theta_i) is the
SVBRDF seen in the geometric frame (what Section 5 must explain with normals).

Then, optionally, seeded Gaussian noise (sigma = noise * (value + 0.01)) and a random
sub-pixel misregistration per image (bilinear resampling by a shift uniform in
[-m, m] pixels on each axis).  Outputs:

    capture.json, images/NNNN.exr|png, [mask.png],
    truth/masks/00.exr ... (weight of each material), truth/normals.exr,
    truth/tangents.exr, truth/materials.json (analytic parameters, plan, seed).

Formats: 'exr' (float32, via imageio.write_exr), 'exr-half' (float16, half the disk),
'png8' / 'png16' (sRGB-encoded, exposure chosen so the brightest ~1% of texels clip:
those channels are saturated at the maximum code value, as in a real LDR capture).

Atomicity: everything is written into a temporary sibling folder which is put in
place at the end (atomic.replace_folder), so a crash never leaves a half capture and
a replaced capture is the old or the new one at every moment; an existing non-empty
output folder is refused unless force=True.  Determinism: all randomness comes from
numpy Generators spawned from one SeedSequence(seed), so the same arguments and seed
give a byte-identical capture.
"""

import json
import os
from pathlib import Path

import numpy as np

from ..atomic import recover, replace_folder, write_file, write_json
from ..errors import ISTError
from ..geometry import plane_positions
from ..rusink import to_frame
from . import brdf
from .masks import emboss_normals, make_masks, smooth_noise, swirl_tangents
from .plan import hemisphere_plan

FORMATS = ("exr", "exr-half", "png8", "png16")

PRESETS = {
    "tiny": dict(size=(16, 16), n_images=24, materials=["red_paper", "gold_foil"],
                 mask_style="soft", noise=0.0, misregistration=0.0, fmt="exr"),
    "demo": dict(size=(128, 128), n_images=200,
                 materials=["red_paper", "gold_foil", "green_ink", "white_card"],
                 mask_style="card", noise=0.01, misregistration=0.0, fmt="exr"),
    "bench": dict(size=(512, 512), n_images=400,
                  materials=["red_paper", "gold_foil", "white_card"],
                  mask_style="soft", noise=0.01, misregistration=0.0, fmt="exr-half"),
}

SIZE_M = (0.10, 0.10)


def _resolve(preset, **over):
    if preset not in PRESETS:
        raise ISTError(f"unknown synth preset {preset!r} (choose from {', '.join(PRESETS)})")
    p = dict(PRESETS[preset])
    p.update(normals=False, anisotropic=False, point_lights=False, sample_mask="none",
             emboss=1.0)
    p.update({k: v for k, v in over.items() if v is not None})
    W, H = (p["size"], p["size"]) if np.isscalar(p["size"]) else tuple(p["size"])
    p["size"] = (int(W), int(H))
    if p["fmt"] not in FORMATS:
        raise ISTError(f"unknown synth format {p['fmt']!r} (choose from {', '.join(FORMATS)})")
    if int(p["n_images"]) < 1 or min(p["size"]) < 2:
        raise ISTError("synth needs at least one image of at least 2x2 texels")
    mats = []
    for m in p["materials"]:
        if isinstance(m, str):
            if m not in brdf.LIBRARY:
                raise ISTError(f"unknown material {m!r} (library: {', '.join(brdf.LIBRARY)})")
            m = brdf.LIBRARY[m]
        mats.append(json.loads(json.dumps(m)))
    if p["anisotropic"] and not any(not brdf.is_isotropic(m) for m in mats):
        mats[-1] = json.loads(json.dumps(brdf.LIBRARY["brushed_metal"]))
    p["materials"] = mats
    return p


def _prepare_out(out_dir, force):
    out = Path(os.path.abspath(Path(out_dir).expanduser()))
    recover(out)
    if out.exists():
        if not out.is_dir():
            raise ISTError(f"{out}: exists and is not a folder; choose another --out")
        if any(out.iterdir()) and not force:
            raise ISTError(f"{out}: folder exists and is not empty; refusing to overwrite it "
                           "(pass --force to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    return out


def write_half_exr(path, a):
    """Write an (H,W,3) or (H,W) image as a ZIP-compressed half-float EXR, atomically."""
    import OpenEXR
    a = np.ascontiguousarray(np.asarray(a, dtype=np.float16))
    channels = {"RGB": a} if a.ndim == 3 else {"Y": a}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}

    def write(tmp):
        with OpenEXR.File(header, channels) as f:
            f.write(tmp)
    write_file(path, write)


def _write_image(path, rgb, fmt):
    """Write one linear image; return the exposure to put in the manifest."""
    from ..imageio import linear_to_srgb, write_exr, write_png
    if fmt == "exr":
        write_exr(path, rgb)
        return 1.0
    if fmt == "exr-half":
        write_half_exr(path, np.minimum(rgb, 65000.0))
        return 1.0
    top = float(np.percentile(rgb, 99.0))
    exposure = 1.0 if top <= 0 else float(np.float32(1.0 / top))   # the top 1% clip
    code = linear_to_srgb(np.clip(rgb.astype(np.float64) * exposure, 0.0, 1.0))
    write_png(path, code, bits=8 if fmt == "png8" else 16)
    return exposure


def _vec(v):
    return [float(x) for x in np.round(np.asarray(v, dtype=np.float64), 9)]


def texel_positions(W, H, size_m=SIZE_M):
    """(H, W, 3) texel centres in the sample frame (docs/capture-format.md, "Sample frame")."""
    return plane_positions(H, W, size_m)


def render(materials, weights, normals, tangents, wi, wo, E, uniform_frame):
    """Linear radiance (H, W, 3) float64 of the SVBRDF for per-texel wi, wo, E (H, W, 3)."""
    K, H, W = weights.shape
    n = normals.reshape(-1, 3).astype(np.float64)
    if uniform_frame:
        wi_l = to_frame(wi.reshape(-1, 3)[:1], n[:1], tangents.reshape(-1, 3)[:1])
        wo_l = to_frame(wo.reshape(-1, 3)[:1], n[:1], tangents.reshape(-1, 3)[:1])
        f = np.zeros((H * W, 3))
        for k, m in enumerate(materials):
            f += weights[k].reshape(-1, 1) * brdf.eval_material(m, wi_l, wo_l)
        cos = np.maximum(wi_l[0, 2], 0.0)
    else:
        t = tangents.reshape(-1, 3).astype(np.float64)
        wi_f, wo_f = wi.reshape(-1, 3), wo.reshape(-1, 3)
        wi_l = to_frame(wi_f, n, t)
        wo_l = to_frame(wo_f, n, t)
        f = np.zeros((H * W, 3))
        for k, m in enumerate(materials):
            wk = weights[k].reshape(-1)
            idx = np.nonzero(wk > 0)[0]
            if len(idx):
                f[idx] += wk[idx, None] * brdf.eval_material(m, wi_l[idx], wo_l[idx])
        cos = np.maximum(wi_l[:, 2], 0.0)[:, None]
    return (f * E.reshape(-1, 3) * cos).reshape(H, W, 3)


def make_capture(out_dir, preset="demo", size=None, n_images=None, seed=0, fmt=None,
                 normals=None, anisotropic=None, point_lights=None, noise=None,
                 misregistration=None, mask_style=None, materials=None, sample_mask=None,
                 force=False, progress=None):
    """Write a synthetic ist-capture v1 folder with ground truth; return its Path.

    size: int or (W, H); n_images; seed (same seed -> byte-identical capture);
    fmt: 'exr' | 'exr-half' | 'png8' | 'png16'; normals: embossed normal map;
    anisotropic: include the anisotropic Ward material and a swirling tangent field;
    point_lights: point lights and a perspective (position) camera instead of distant
    ones; noise: relative Gaussian noise; misregistration: max sub-pixel shift (px);
    mask_style: 'soft' | 'hard' | 'halftone' | 'diffusion' | 'card'; materials: names from
    brdf.LIBRARY or material dicts; sample_mask: 'none' | 'disk' (writes mask.png);
    progress: callback(done, total).  None means the preset's value.
    """
    p = _resolve(preset, size=size, n_images=n_images, fmt=fmt, normals=normals,
                 anisotropic=anisotropic, point_lights=point_lights, noise=noise,
                 misregistration=misregistration, mask_style=mask_style, materials=materials,
                 sample_mask=sample_mask)
    out = _prepare_out(out_dir, force)
    W, H = p["size"]
    n_img = int(p["n_images"])
    ss = np.random.SeedSequence(int(seed))
    rng_plan, rng_mask, rng_geo, rng_noise = (np.random.default_rng(s) for s in ss.spawn(4))
    mats = p["materials"]
    K = len(mats)

    weights = make_masks((H, W), K, rng_mask, p["mask_style"])
    nmap, tmap = _normals_and_tangents(p, weights, rng_geo)
    mask = _sample_mask(p["sample_mask"], W, H)

    lights, views = hemisphere_plan(n_img, rng_plan)
    pos = texel_positions(W, H)
    dist = 4.0 * max(SIZE_M)
    uniform_frame = (not p["normals"]) and (not p["anisotropic"]) and (not p["point_lights"])
    from .. import imageio as _imageio  # noqa: F401  (fail early if OIIO/OpenEXR are missing)

    def build(tmp):
        (tmp / "images").mkdir()
        (tmp / "truth" / "masks").mkdir(parents=True)
        ext = "exr" if p["fmt"].startswith("exr") else "png"
        entries = []
        for i in range(n_img):
            wi, wo, E, light, view, intensity = _shot(lights[i], views[i], pos, dist,
                                                      p["point_lights"])
            img = render(mats, weights, nmap, tmap, wi, wo, E, uniform_frame)
            img = _degrade(img, mask, rng_noise, float(p["noise"]), float(p["misregistration"]))
            name = f"images/{i:04d}.{ext}"
            exposure = _write_image(tmp / name, img, p["fmt"])
            entries.append({"file": name, "light": light, "light_intensity": intensity, "view": view,
                            "exposure": exposure})
            if progress is not None:
                progress(i + 1, n_img)
        _write_truth(tmp, p, preset, int(seed), weights, nmap, tmap)
        _write_manifest(tmp, preset, int(seed), ext, entries,
                        mask if p["sample_mask"] != "none" else None)

    return replace_folder(out, build, force=True)


def _normals_and_tangents(p, weights, rng_geo):
    """The truth normal and tangent maps (H, W, 3) float32: flat +z and +x unless
    p["normals"] (embossed: the first non-paper material raised, plus grain; the
    tangents made orthogonal to them) or p["anisotropic"] (a swirling tangent field)."""
    K, H, W = len(weights), *weights.shape[1:]
    if p["normals"]:
        # embossed: the foil/ink regions (first non-paper materials) are raised, plus grain
        relief = weights[1] if K > 1 else np.zeros((H, W), np.float32)
        from scipy import ndimage
        relief = ndimage.gaussian_filter(relief.astype(np.float64), 1.5)
        # relief height in units of the texel pitch: edge slopes of about 0.27 * emboss
        height = p["emboss"] * (SIZE_M[0] / W) * (relief + 0.15 * smooth_noise((H, W), rng_geo, 3.0))
        nmap = emboss_normals(height, SIZE_M)
    else:
        nmap = np.zeros((H, W, 3), np.float32)
        nmap[..., 2] = 1
    if p["anisotropic"]:
        tmap = swirl_tangents(nmap, turns=0.5)
    else:
        tmap = np.zeros((H, W, 3), np.float32)
        tmap[..., 0] = 1
        if p["normals"]:
            t = tmap.astype(np.float64)
            nn = nmap.astype(np.float64)
            t -= np.sum(t * nn, axis=-1, keepdims=True) * nn
            tmap = (t / np.linalg.norm(t, axis=-1, keepdims=True)).astype(np.float32)
    return nmap, tmap


def _sample_mask(kind, W, H):
    """(H, W) bool: every texel ('none') or the disk inscribed in the sample ('disk')."""
    mask = np.ones((H, W), bool)
    if kind == "disk":
        y, x = np.mgrid[0:H, 0:W]
        mask = ((x + 0.5) / W - 0.5) ** 2 + ((y + 0.5) / H - 0.5) ** 2 <= 0.25
    elif kind != "none":
        raise ISTError(f"unknown sample_mask {kind!r} (none, disk)")
    return mask


def _shot(light_dir, view_dir, pos, dist, point_lights):
    """One shot of the plan: per-texel wi, wo (H, W, 3), irradiance scale E and the
    manifest's light, view and light_intensity. Distant: the plan's directions, E = 1.
    Point lights: a point light and a position camera at `dist` along them, intensity
    dist^2 (so E = 1 at the distance of the centre), E falling off as 1/r^2."""
    H, W = pos.shape[:2]
    if point_lights:
        lpos = light_dir * dist
        cpos = view_dir * dist
        dl = lpos[None, None] - pos
        rl = np.linalg.norm(dl, axis=-1, keepdims=True)
        wi = dl / rl
        dv = cpos[None, None] - pos
        wo = dv / np.linalg.norm(dv, axis=-1, keepdims=True)
        I = dist ** 2
        E = np.broadcast_to(I / rl ** 2, (H, W, 3))
        return wi, wo, E, {"position": _vec(lpos)}, {"position": _vec(cpos)}, [I, I, I]
    wi = np.broadcast_to(light_dir, (H, W, 3))
    wo = np.broadcast_to(view_dir, (H, W, 3))
    E = np.ones((H, W, 3))
    return wi, wo, E, {"direction": _vec(light_dir)}, {"direction": _vec(view_dir)}, [1.0, 1.0, 1.0]


def _degrade(img, mask, rng_noise, noise_rel, mis):
    """What a camera adds to a rendered image: relative Gaussian noise, a sub-pixel shift
    of up to `mis` px (misregistration), then clipped at 0 and zero outside the mask;
    float32."""
    if noise_rel > 0:
        img = img + rng_noise.standard_normal(img.shape) * noise_rel * (img + 0.01)
    if mis > 0:
        from scipy import ndimage
        sh = rng_noise.uniform(-mis, mis, 2)
        img = np.stack([ndimage.shift(img[..., c], sh, order=1, mode="nearest")
                        for c in range(3)], axis=-1)
    return np.where(mask[..., None], np.maximum(img, 0.0), 0.0).astype(np.float32)


def _write_manifest(tmp, preset, seed, ext, entries, mask):
    """capture.json (ist-capture v1, rectified, sRGB for PNG images) and, when a sample
    mask is given, mask.png."""
    doc = {
        "format": "ist-capture", "version": 1, "name": f"synthetic-{preset}",
        "rectified": True, "size_m": list(SIZE_M),
        "color_space": "srgb" if ext == "png" else "linear",
        "images": entries,
        "generator": {"tool": "ist_addon.synth", "preset": preset, "seed": seed},
    }
    if mask is not None:
        from ..imageio import write_png
        write_png(tmp / "mask.png", mask.astype(np.uint8) * 255)
        doc["mask"] = "mask.png"
    write_json(tmp / "capture.json", doc)


def _write_truth(tmp, p, preset, seed, weights, nmap, tmap):
    """truth/: the material masks, normals and tangents as EXR and materials.json saying
    how the capture was made."""
    from ..imageio import write_exr
    K, H, W = len(weights), *weights.shape[1:]
    for k in range(K):
        write_exr(tmp / "truth" / "masks" / f"{k:02d}.exr", weights[k])
    write_exr(tmp / "truth" / "normals.exr", nmap)
    write_exr(tmp / "truth" / "tangents.exr", tmap)
    truth = {
        "materials": p["materials"], "mask_style": p["mask_style"], "seed": seed,
        "preset": preset, "size": [W, H], "n_images": int(p["n_images"]), "format": p["fmt"],
        "normals": bool(p["normals"]), "anisotropic": bool(p["anisotropic"]),
        "point_lights": bool(p["point_lights"]), "noise": float(p["noise"]),
        "misregistration": float(p["misregistration"]), "sample_mask": p["sample_mask"],
        "masks": [f"masks/{k:02d}.exr" for k in range(K)],
        "pixel_model": "pixel = sum_k w_k f_k(R wi, R wo) * E * max(0, n.wi)",
    }
    write_json(tmp / "truth" / "materials.json", truth)
