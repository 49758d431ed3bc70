"""A shade tree's Principled fit as a textured glTF 2.0 plane, without Blender (issue 12, item 4).

    glb = build_glb(tree_dir)            # bytes of a .glb (pygltflib; PNGs by OpenImageIO)
    export_glb(tree_dir, out, force)     # written atomically

The plane: the sample's size_m (x along the columns, y up the rows, +z out: the sample
frame of docs/capture-format.md), as glTF's +Y-up coordinates (x, z, -y), one quad of
two triangles with NORMAL, TANGENT (+x, w = +1) and TEXCOORD_0. Texel (r, c) sits at
glTF texture coordinates ((c + 0.5)/W, (r + 0.5)/H), row 0 of every PNG on top: Blender's
importer flips v, giving the Blender import's u = (c + 0.5)/W, v = 1 - (r + 0.5)/H.

The material, from pbr/ (pbr/store.py), everything embedded in the binary chunk:

    baseColorTexture           base_color, sRGB (glTF's colour textures are sRGB)
    metallicRoughnessTexture   G roughness, B metallic (linear; R = 1, no occlusion)
    normalTexture              the tree's normal_map.exr (Tree 3), 0.5 n + 0.5: the
                               plane's tangent frame is the sample frame and both use the
                               OpenGL convention (green toward the top row)
    KHR_materials_specular     when the fit moves level or tint off Blender's defaults
                               (0.5, white). Blender's importer reads Specular IOR Level =
                               specularFactor A / 2 and Specular Tint = specularColor:
                               A = min(2 level, 1) (exact for level <= 0.5, glTF caps
                               specularFactor at 1; A of a grey RGBA texture, unassociated),
                               specularColor = tint max(2 level, 1), its peak as
                               specularColorFactor, the rest an sRGB texture of its own,
                               so F0 = 0.08 level tint survives above 0.5 too
    KHR_materials_clearcoat    when the fit has a coat: R coat_weight, G coat_roughness
                               of one texture, the coat normal = the normal map
    KHR_materials_anisotropy   anisotropic fits: R, G the direction (cos, sin) of the
                               rotation about the UV tangent (fold_rotation: the texel's
                               tangent map folded in), B the strength
    KHR_materials_ior          only when the fit's IOR is not glTF's 1.5

Samplers: magFilter NEAREST and minFilter NEAREST_MIPMAP_NEAREST (the tree's texels, as
the Blender import's Closest interpolation: Blender's importer takes Closest only when
both filters are nearest, and Linear, which blends neighbouring texels, otherwise),
CLAMP_TO_EDGE (Blender's EXTEND).
pygltflib (MIT, pure Python) builds and serializes the document: the usual maintained
glTF library for Python, no native code, and it reads the file back for checking.
"""

import math
import tempfile
from pathlib import Path

import numpy as np

from .errors import ISTError
from .imageio import linear_to_srgb, read_pixels
from .pbr.rotation import fold_rotation

NEAREST, NEAREST_MIPMAP_NEAREST, CLAMP = 9728, 9984, 33071
FLOAT, UINT16 = 5126, 5123
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
# Every texture is a 16-bit PNG: at 8 bits the roughness and normal steps alone put a
# near-mirror render 3.2% off the PBR material (0.15-0.33% at 16 bits; Blender's own
# exporter also writes 16-bit PNGs for these maps).
CODE = 65535
SPEC_TOL = 1e-3            # level / tint this close to (0.5, 1) everywhere: no extension


class GLTFExportError(ISTError):
    def __init__(self, file, problem):
        super().__init__(f"{file}: {problem}")


# ---------------------------------------------------------------- textures (numpy)

def _u16(x):
    return np.rint(np.clip(np.asarray(x, np.float64), 0.0, 1.0) * CODE).astype(np.uint16)


def _grey(a):
    a = np.asarray(a, np.float64)
    return a[..., 0] if a.ndim == 3 else a


def texture_arrays(pbr, normal_colours=None, normals=None, tangents=None):
    """{texture name: uint16 (H, W, C) image, row 0 on top} and the material's factors
    (a dict of the glTF fields that are not textures)."""
    m = pbr.maps
    H, W = m["base_color"].shape[:2]
    one = np.ones((H, W))
    tex, factors = {}, {}
    tex["base_color"] = _u16(linear_to_srgb(np.clip(m["base_color"], 0, 1)))
    tex["metallic_roughness"] = _u16(np.stack([one, _grey(m.get("roughness", 0.5 * one)),
                                              _grey(m.get("metallic", 0 * one))], -1))
    if normal_colours is not None:
        tex["normal"] = _u16(normal_colours)
    level = _grey(m.get("specular_ior_level", 0.5 * one))
    tint = np.asarray(m.get("specular_tint", np.ones((H, W, 3))), np.float64)
    if np.abs(level - 0.5).max() > SPEC_TOL or np.abs(tint - 1.0).max() > SPEC_TOL:
        colour = tint * np.maximum(2.0 * level, 1.0)[..., None]
        peak = float(max(colour.max(), 1e-6))
        a = np.minimum(2.0 * level, 1.0)[..., None]
        tex["specular"] = _u16(np.concatenate([a, a, a, a], -1))     # data: A (grey RGB)
        tex["specular_color"] = _u16(linear_to_srgb(np.clip(colour / peak, 0, 1)))
        factors["specular_color"] = [peak] * 3
    if "coat_weight" in m:
        tex["clearcoat"] = _u16(np.stack([_grey(m["coat_weight"]),
                                         _grey(m.get("coat_roughness", 0.03 * one)), 0 * one], -1))
    if "anisotropic" in m:
        rot = fold_rotation(_grey(m.get("anisotropic_rotation", 0 * one)), normals, tangents)
        a = 2 * np.pi * rot.astype(np.float64)
        tex["anisotropy"] = _u16(np.stack([0.5 * np.cos(a) + 0.5, 0.5 * np.sin(a) + 0.5,
                                          _grey(m["anisotropic"])], -1))
    ior = float(pbr.params.get("fixed", {}).get("ior", 1.5))
    if abs(ior - 1.5) > 1e-6:
        factors["ior"] = ior
    return tex, factors


def encode_png(a):
    """uint16 (H, W, C) -> 16-bit PNG bytes through OpenImageIO. RGBA is written as unassociated
    alpha ("oiio:UnassociatedAlpha"): OIIO would otherwise divide RGB by A, and A here is
    data (the specular level), not coverage."""
    from .imageio import oiio_module
    oiio = oiio_module()
    a = np.ascontiguousarray(a, np.uint16)
    h, w, c = a.shape
    with tempfile.TemporaryDirectory(prefix="ist-gltf-") as tmp:
        f = str(Path(tmp) / "t.png")
        out = oiio.ImageOutput.create(f)
        spec = oiio.ImageSpec(w, h, c, "uint16")
        spec.attribute("oiio:UnassociatedAlpha", 1)
        ok = out is not None and out.open(f, spec) and out.write_image(a)
        err = out.geterror() if out is not None else oiio.geterror()
        if out is not None:
            out.close()
        if not ok:
            raise ISTError(f"cannot encode a PNG texture ({err.strip() or 'OpenImageIO'})")
        return Path(f).read_bytes()


def encode_pngs(images):
    """{name: uint16 image} -> {name: PNG bytes}."""
    return {name: encode_png(a) for name, a in images.items()}


# ---------------------------------------------------------------- the document

def plane_geometry(size_m):
    """positions (4, 3), normals, tangents (4, 4), uvs (4, 2) in glTF axes, indices (6,)."""
    sx, sy = size_m
    xy = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], np.float64) * 0.5
    pos = np.stack([xy[:, 0] * sx, np.zeros(4), -xy[:, 1] * sy], -1)       # (x, z, -y)
    uv = np.stack([xy[:, 0] + 0.5, 0.5 - xy[:, 1]], -1)                     # v down: row 0 on top
    normals = np.tile([0.0, 1.0, 0.0], (4, 1))
    tangents = np.tile([1.0, 0.0, 0.0, 1.0], (4, 1))
    return pos, normals, tangents, uv, np.array([0, 1, 2, 0, 2, 3], np.uint16)


class _Blob:
    """The binary chunk: bufferViews appended 4-byte aligned."""

    def __init__(self, gltf):
        self.gltf, self.data = gltf, bytearray()

    def view(self, payload, target=None):
        import pygltflib as G
        while len(self.data) % 4:
            self.data.append(0)
        self.gltf.bufferViews.append(G.BufferView(buffer=0, byteOffset=len(self.data),
                                                  byteLength=len(payload), target=target))
        self.data += payload
        return len(self.gltf.bufferViews) - 1

    def accessor(self, array, kind, bounds=False):
        import pygltflib as G
        a = np.ascontiguousarray(array)
        ctype = UINT16 if a.dtype == np.uint16 else FLOAT
        a = a if ctype == UINT16 else a.astype(np.float32)
        target = ELEMENT_ARRAY_BUFFER if ctype == UINT16 else ARRAY_BUFFER
        acc = G.Accessor(bufferView=self.view(a.tobytes(), target), componentType=ctype,
                         count=int(a.shape[0]), type=kind)
        if bounds:
            acc.min, acc.max = a.min(axis=0).tolist(), a.max(axis=0).tolist()
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1


def build_document(pbr, size_m, normal_colours=None, normals=None, tangents=None,
                   name="IST Material"):
    """The pygltflib.GLTF2 of the textured plane (binary blob set)."""
    import pygltflib as G
    images, factors = texture_arrays(pbr, normal_colours, normals, tangents)
    pngs = encode_pngs(images)
    g = G.GLTF2(asset=G.Asset(version="2.0", generator="Inverse Shade Trees (ist export)"))
    blob = _Blob(g)
    pos, nrm, tan, uv, idx = plane_geometry(size_m)
    attrs = G.Attributes(POSITION=blob.accessor(pos, "VEC3", bounds=True),
                         NORMAL=blob.accessor(nrm, "VEC3"), TANGENT=blob.accessor(tan, "VEC4"),
                         TEXCOORD_0=blob.accessor(uv, "VEC2"))
    indices = blob.accessor(idx, "SCALAR")
    g.samplers.append(G.Sampler(magFilter=NEAREST, minFilter=NEAREST_MIPMAP_NEAREST,
                                wrapS=CLAMP, wrapT=CLAMP))
    tex_index = {}
    for key, png in pngs.items():
        g.images.append(G.Image(bufferView=blob.view(png), mimeType="image/png", name=key))
        g.textures.append(G.Texture(sampler=0, source=len(g.images) - 1, name=key))
        tex_index[key] = len(g.textures) - 1

    mat = G.Material(name=name, pbrMetallicRoughness=G.PbrMetallicRoughness(
        baseColorTexture=G.TextureInfo(index=tex_index["base_color"]),
        metallicRoughnessTexture=G.TextureInfo(index=tex_index["metallic_roughness"]),
        baseColorFactor=[1.0, 1.0, 1.0, 1.0], metallicFactor=1.0, roughnessFactor=1.0),
        emissiveFactor=None)
    ext = {}
    if "normal" in tex_index:
        mat.normalTexture = G.NormalMaterialTexture(index=tex_index["normal"])
    if "specular" in tex_index:
        ext["KHR_materials_specular"] = {
            "specularFactor": 1.0, "specularTexture": {"index": tex_index["specular"]},
            "specularColorFactor": factors["specular_color"],
            "specularColorTexture": {"index": tex_index["specular_color"]}}
    if "clearcoat" in tex_index:
        t = {"index": tex_index["clearcoat"]}
        cc = {"clearcoatFactor": 1.0, "clearcoatTexture": t, "clearcoatRoughnessFactor": 1.0,
              "clearcoatRoughnessTexture": dict(t)}
        if "normal" in tex_index:
            cc["clearcoatNormalTexture"] = {"index": tex_index["normal"]}
        ext["KHR_materials_clearcoat"] = cc
    if "anisotropy" in tex_index:
        ext["KHR_materials_anisotropy"] = {"anisotropyStrength": 1.0, "anisotropyRotation": 0.0,
                                           "anisotropyTexture": {"index": tex_index["anisotropy"]}}
    if "ior" in factors:
        ext["KHR_materials_ior"] = {"ior": factors["ior"]}
    mat.extensions = ext
    g.materials.append(mat)
    g.meshes.append(G.Mesh(name="IST Plane", primitives=[G.Primitive(
        attributes=attrs, indices=indices, material=0, mode=4)]))
    g.nodes.append(G.Node(name="IST Plane", mesh=0))
    g.scenes.append(G.Scene(nodes=[0]))
    g.scene = 0
    g.extensionsUsed = sorted(ext)
    g.buffers.append(G.Buffer(byteLength=len(blob.data)))
    g.set_binary_blob(bytes(blob.data))
    return g


def _tree_inputs(tree_dir):
    from .istfile import load_tree
    from .pbr.store import load_pbr
    tree_dir = Path(tree_dir)
    if tree_dir.name == "tree.json":
        tree_dir = tree_dir.parent
    tree = load_tree(tree_dir)
    pbr = load_pbr(tree_dir)
    if pbr is None:
        raise GLTFExportError(tree_dir / "pbr", "the tree has no Principled fit (run "
                              f"`python -m ist_addon pbr {tree_dir}` first)")
    colours = None
    if pbr.normal_map is not None:
        colours = read_pixels(pbr.normal_map).rgb.astype(np.float64)
    H, W = tree.shape
    size_m = tuple(tree.size_m) if tree.size_m else (1.0, H / W)
    if not all(math.isfinite(s) and s > 0 for s in size_m):
        raise GLTFExportError(tree_dir / "tree.json", f"size_m {list(size_m)} is not positive")
    return tree_dir, tree, pbr, colours, size_m


def build_glb(tree_dir):
    """The bytes of a .glb of the tree's textured plane."""
    tree_dir, tree, pbr, colours, size_m = _tree_inputs(tree_dir)
    g = build_document(pbr, size_m, colours, tree.normals, tree.tangents,
                       name=f"IST {tree_dir.stem}")
    return b"".join(g.save_to_bytes())


def export_glb(tree_dir, out, force=False):
    """Write the .glb to `out` atomically; returns (out, byte count)."""
    from .atomic import write_file
    out = Path(out)
    if out.suffix.lower() != ".glb":
        raise GLTFExportError(out, "the output must be a .glb (binary glTF, textures embedded)")
    if out.exists() and not force:
        raise GLTFExportError(out, "exists; pass --force to replace it")
    data = build_glb(tree_dir)
    write_file(out, data)
    return out, len(data)
