"""The `pbr/` folder of a `.ist` tree: the Principled fit, written atomically, validated.

    pbr/params.json      format "ist-pbr", model_version, distribution MULTI_GGX, the
                         per-basis parameters and fit errors, the map files, the cells
    pbr/<name>.exr       one map per fitted Principled input, on the texel grid (row 0
                         on top, like weights/): base_color RGB, metallic, roughness,
                         specular_ior_level, specular_tint RGB, anisotropic and
                         anisotropic_rotation (anisotropic trees), coat_weight and
                         coat_roughness (when a basis has a coat); float32, linear
    params.json "normal_map", "tangents": the tree's own files (relative to the tree
                         folder), not copied

Inputs not in `maps` take the values of `fixed` (IOR 1.5, Diffuse Roughness 0, Coat IOR
1.5) or Blender's defaults. `save_pbr` replaces `pbr/` as one folder (atomic.replace_folder);
`write_pbr_folder` / `write_pbr` write into a folder being built (istfile.save_tree's
build, so that one atomic write covers the whole tree); istfile.load_tree attaches
`load_pbr`'s PBRMaterial as tree.pbr.
"""

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import atomic
from ..errors import ISTError
from ..imageio import ImageReadError, read_pixels, write_exr
from . import fit as F

FORMAT = "ist-pbr"
FOLDER = "pbr"
FIXED = {"ior": 1.5, "diffuse_roughness": 0.0, "coat_ior": 1.5}


class PBRFileError(ISTError):
    def __init__(self, file, problem):
        super().__init__(f"{file}: {problem}")


@dataclass
class PBRMaterial:
    """A loaded pbr/ folder: params.json as read, and the maps by Principled input name."""
    params: dict
    maps: dict              # name -> (H, W) or (H, W, 3) float32
    normal_map: object      # Path of the tree's normal map, or None
    tangents: object


def params_doc(result, tree, normal_map="normal_map.exr"):
    H, W = tree.shape
    has_n = tree.normals is not None
    return {
        "format": FORMAT, "model_version": F.MODEL_VERSION, "distribution": F.DISTRIBUTION,
        "texels": [int(H), int(W)], "n_terms": tree.n_terms, "grid": result.grid.to_dict(),
        "cells": {"source": result.cells_source, "conf_min": F.CONF_MIN,
                  "n_measured": int(np.count_nonzero(result.conf > F.CONF_MIN))},
        "texel_method": result.method, "lattice_steps": result.steps, "fixed": FIXED,
        "bases": [f.to_json() for f in result.bases],
        "maps": {n: f"{n}.exr" for n in result.names},
        "normal_map": normal_map if has_n else None,
        "tangents": "tangents.exr" if tree.tangents is not None else None,
    }


def write_pbr_folder(folder, result, tree):
    """Write params.json and the maps into `folder` (created if missing; not atomic)."""
    folder = Path(folder)
    folder.mkdir(exist_ok=True)
    doc = params_doc(result, tree)
    for n, rel in doc["maps"].items():
        write_exr(folder / rel, result.maps[n])
    (folder / "params.json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return folder


def write_pbr(folder, pbr, tree):
    """Write a fit into `folder` (save_tree's build): a tree_fit.TreeFit as
    write_pbr_folder does, or a loaded PBRMaterial as it was read (its params.json with
    the normal map and tangents of `tree`, its maps under their names)."""
    if not isinstance(pbr, PBRMaterial):
        return write_pbr_folder(folder, pbr, tree)
    folder = Path(folder)
    folder.mkdir(exist_ok=True)
    doc = dict(pbr.params, normal_map="normal_map.exr" if tree.normals is not None else None,
               tangents="tangents.exr" if tree.tangents is not None else None)
    for n, rel in doc["maps"].items():
        write_exr(folder / rel, pbr.maps[n])
    (folder / "params.json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return folder


def basis_records(pbr):
    """[{'params', 'rel_rms', 'rms', 'n_cells', 'coat_tried'}] per basis of a TreeFit or a
    loaded PBRMaterial (params.json "bases")."""
    if isinstance(pbr, PBRMaterial):
        return list(pbr.params["bases"])
    return [f.to_json() for f in pbr.bases]


def save_pbr(tree_dir, result, tree):
    """Replace `tree_dir`/pbr with the fit, atomically. ISTError when it cannot be written."""
    tree_dir = Path(tree_dir)
    out = tree_dir / FOLDER
    try:
        return atomic.replace_folder(out, lambda tmp: write_pbr_folder(tmp, result, tree), force=True)
    except OSError as exc:
        raise ISTError(f"{out}: cannot write ({exc.strerror or exc})") from None


# ---------------------------------------------------------------- reading

def _read(f, what):
    try:
        img = read_pixels(f)
    except ImageReadError as exc:
        raise PBRFileError(f, f"{what}: {exc.problem}") from None
    names = [n.split(".")[-1].upper() for n in img.header.channelnames]
    gray = img.header.nchannels == 1 or not all(c in names for c in "RGB")
    return img.rgb[..., :1] if gray else img.rgb


def load_pbr(tree_dir):
    """Read and validate `tree_dir`/pbr (None when the tree has none): params.json, every
    map (size = the texel grid of tree.json, finite, in its input's range), the normal
    map and tangents it names. ISTError naming the file and the problem."""
    tree_dir = Path(tree_dir)
    if tree_dir.name == "tree.json":
        tree_dir = tree_dir.parent
    folder = tree_dir / FOLDER
    if not folder.exists():
        return None
    pj = folder / "params.json"
    try:
        doc = json.loads(pj.read_text())
    except FileNotFoundError:
        raise PBRFileError(pj, "not found (the pbr folder has no params.json)") from None
    except json.JSONDecodeError as exc:
        raise PBRFileError(pj, f"not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise PBRFileError(pj, f"format should be {FORMAT!r}")
    if doc.get("model_version") != F.MODEL_VERSION:
        raise PBRFileError(pj, f"model_version {doc.get('model_version')!r} is not supported "
                           f"(this version reads {F.MODEL_VERSION})")
    if doc.get("distribution") not in ("MULTI_GGX", "GGX"):
        raise PBRFileError(pj, f"distribution {doc.get('distribution')!r} is not MULTI_GGX or GGX")
    try:
        tdoc = json.loads((tree_dir / "tree.json").read_text())
        H, W = (int(v) for v in tdoc["texels"])
        K = int(tdoc["n_terms"])
    except (OSError, ValueError, KeyError, TypeError):
        raise PBRFileError(tree_dir / "tree.json", "cannot read the texel grid (texels, n_terms)") from None
    if doc.get("texels") != [H, W]:
        raise PBRFileError(pj, f"texels {doc.get('texels')!r}, the tree's grid is {[H, W]}")
    bases = doc.get("bases")
    if not isinstance(bases, list) or len(bases) != K:
        raise PBRFileError(pj, f"bases: expected {K} entries (one per basis), got "
                           f"{len(bases) if isinstance(bases, list) else type(bases).__name__}")
    for k, b in enumerate(bases):
        p = b.get("params") if isinstance(b, dict) else None
        if not isinstance(p, dict) or not all(n in F.PARAMS for n in p):
            raise PBRFileError(pj, f"bases[{k}].params: missing or has an unknown input")
    maps_ref = doc.get("maps")
    if not isinstance(maps_ref, dict) or "base_color" not in maps_ref:
        raise PBRFileError(pj, "maps: expected an object with at least base_color")
    maps = {}
    for name, rel in maps_ref.items():
        if name not in F.PARAMS:
            raise PBRFileError(pj, f"maps: unknown Principled input {name!r}")
        f = (folder / str(rel)).resolve()
        if folder.resolve() not in f.parents:
            raise PBRFileError(pj, f"maps.{name}: path {rel!r} escapes the pbr folder")
        a = _read(f, name)
        c, lo, hi, _ = F.PARAMS[name]
        if a.shape[:2] != (H, W) or a.shape[-1] < c:
            raise PBRFileError(f, f"{name} is {a.shape[1]}x{a.shape[0]}x{a.shape[-1]}, "
                               f"expected {W}x{H}x{c} (the texel grid)")
        a = a[..., :c] if c == 3 else a[..., 0]
        bad = np.count_nonzero(~np.isfinite(a))
        if bad:
            raise PBRFileError(f, f"{name}: {bad} non-finite values")
        lo = 0.0 if name == "roughness" or name == "coat_roughness" else lo
        if a.min() < lo - 1e-6 or a.max() > hi + 1e-6:
            raise PBRFileError(f, f"{name}: values in [{a.min():.4g}, {a.max():.4g}], "
                               f"outside [{lo:g}, {hi:g}]")
        maps[name] = a.astype(np.float32)
    refs = {}
    for key in ("normal_map", "tangents"):
        rel = doc.get(key)
        refs[key] = None
        if rel:
            f = tree_dir / str(rel)
            if not f.is_file():
                raise PBRFileError(pj, f"{key}: {rel!r} is not a file of the tree")
            refs[key] = f
    return PBRMaterial(doc, maps, refs["normal_map"], refs["tangents"])
