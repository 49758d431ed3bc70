"""Tree 3 tangents through decompose (Section 5): on a synthetic capture whose brushed
metal has a swirling tangent field, the tangent line error about the normal is at
most 10 degrees wherever the true material's anisotropy max(alpha)/min(alpha) >= 3.

Convention: the synthetic brushed metal (synth/brdf.py) has its tangent along the
narrow lobe axis (alpha_x < alpha_y), so the fit is asked for tangent_axis='narrow';
fit_ward's default 'wide' would put the tangent 90 degrees away.
"""

import json

import numpy as np

from ist_addon.capture import load_capture
from ist_addon.decompose import Options, decompose
from ist_addon.imageio import read_pixels
from ist_addon.normals import tangent_error
from ist_addon.synth import make_capture


def _anisotropy(material):
    r = [max(l["alpha_x"], l["alpha_y"]) / min(l["alpha_x"], l["alpha_y"])
         for l in material["lobes"] if l["type"] == "ward"]
    return max(r, default=1.0)


def test_tangents_follow_the_brushing_where_the_material_is_anisotropic(tmp_path, capsys):
    cap_dir = make_capture(tmp_path / "cap", preset="demo", size=(16, 16), n_images=200, normals=True,
                           anisotropic=True, seed=4)
    truth = json.loads((cap_dir / "truth" / "materials.json").read_text())
    masks = np.stack([read_pixels(cap_dir / "truth" / m).rgb[..., 0] for m in truth["masks"]])
    ratio = np.array([_anisotropy(m) for m in truth["materials"]])
    brushed = [m for m in truth["materials"] if _anisotropy(m) >= 3]
    assert brushed and all(l["alpha_x"] < l["alpha_y"] for m in brushed for l in m["lobes"]
                           if l["type"] == "ward")
    # texels made (>= 90%) of a material with anisotropy >= 3
    where = (masks * (ratio >= 3)[:, None, None]).sum(0) >= 0.9
    assert where.sum() >= 10

    tree = decompose(load_capture(cap_dir), Options(terms=4, normals="on", tangent_axis="narrow",
                                                    normal_iterations=1, pbr=False))   # frames only
    t_true = read_pixels(cap_dir / "truth" / "tangents.exr").rgb
    n_true = read_pixels(cap_dir / "truth" / "normals.exr").rgb
    err = np.degrees(tangent_error(tree.tangents, t_true, n_true))[where]
    with capsys.disabled():
        print(f"\n[tangents] {int(where.sum())} anisotropic texels: tangent error mean {err.mean():.2f}, "
              f"max {err.max():.2f} deg; alternation trace {tree.errors['normals']['trace']}")
    assert err.max() <= 10.0
    assert tree.options["tangent_axis"] == "narrow"
