"""The report's Principled section (issue 12): each basis BRDF beside its Principled fit.

Per basis rho_t: a lit sphere of the tabular basis (the Tree 1 table, Section 3) and, on
the same sphere under the same light, the Principled BSDF with the fitted per-basis
parameters (pbr.principled.eval_principled; as the fit compares it with the folded
cells, the mean of both orders of (w_i, w_o), pbr/fit.py), the parameters and the fit's
error (relative and absolute RMS of f_r on the measured cells). Then the texel maps
(pbr/, on the weights' grid) as thumbnails.
"""

import numpy as np

from .report_html import esc, img
from .report_images import WEIGHT_CMAP, lit_sphere, save_image, save_rgb, save_scalar, sphere_image
from .report_materials import swatch
from .tree import Basis, Term

SPHERE = 128                # pixels a side

# how params.json's texel_method made the maps, as the report says it
METHODS = {"lattice": "one Principled BSDF fitted to the mix of the bases' fits by the texel's "
                      "weights (on a lattice of weights, interpolated)",
           "blend": "a blend of the bases' parameters by the weights"}

# parameter -> what the table calls it (Blender's socket names)
LABELS = {"base_color": "Base Color", "metallic": "Metallic", "roughness": "Roughness",
          "specular_ior_level": "Specular IOR Level", "specular_tint": "Specular Tint",
          "anisotropic": "Anisotropic", "anisotropic_rotation": "Anisotropic Rotation",
          "coat_weight": "Coat Weight", "coat_roughness": "Coat Roughness"}


def tabular_basis(basis):
    """The basis as its tabular leaf alone (the table the fit was fitted to), or as it is
    when the tree keeps no table."""
    if basis.tabular is None:
        return basis
    return Basis([Term([basis.tabular], kind="tabular")], basis.tabular)


def tabular_sphere(basis, gain=None, size=SPHERE):
    """(size, size, 3) uint8: the tabular basis on report_images' lit sphere, times the
    per-channel `gain` the fit scaled it by (params.json bases[k].gain; None: 1)."""
    if gain is None:
        return sphere_image(tabular_basis(basis), size)
    from .evaluate import eval_basis, half_diff_coords
    tab, g = tabular_basis(basis), np.asarray(gain, float)
    return lit_sphere(lambda wi, wo: eval_basis(tab, half_diff_coords(wi, wo)) * g, size)


def principled_brdf(params):
    """brdf(wi, wo) -> (n, 3) f_r of the fitted Principled with `params` (the folded model
    of the fit, fit.cell_model; IOR, Diffuse Roughness and Coat IOR at the fit's fixed
    values, which are the Principled defaults)."""
    from .pbr import fit as F
    values = {n: np.asarray(v, float) for n, v in params.items()}
    return lambda wi, wo: F.cell_model(values, wi, wo)


def principled_sphere(params, size=SPHERE):
    """(size, size, 3) uint8: the Principled fit on report_images' lit sphere."""
    return lit_sphere(principled_brdf(params), size)


def fit_summary(pbr):
    """{'bases': per-basis records, 'maps': name -> array, 'source', 'method',
    'distribution'} of a pbr.tree_fit.TreeFit or a loaded pbr.store.PBRMaterial."""
    from .pbr import fit as F
    from .pbr.store import PBRMaterial, basis_records
    if isinstance(pbr, PBRMaterial):
        p = pbr.params
        return {"bases": basis_records(pbr), "maps": pbr.maps, "distribution": p.get("distribution"),
                "source": (p.get("cells") or {}).get("source"), "method": p.get("texel_method")}
    return {"bases": basis_records(pbr), "maps": pbr.maps, "distribution": F.DISTRIBUTION,
            "source": pbr.cells_source, "method": pbr.method}


def _value(name, v):
    if isinstance(v, (list, tuple)):
        text = "(" + ", ".join(f"{x:.3f}" for x in v) + ")"
        if name == "base_color":
            text += f' <span class="swatch" style="background:{swatch(v)}"></span>'
        return text
    return f"{v:.3f}"


def params_table(params):
    """The fitted parameters, one row each, in Blender's socket names (HTML)."""
    rows = [(esc(LABELS.get(n, n)), _value(n, params[n])) for n in LABELS if n in params]
    rows += [(esc(n), _value(n, v)) for n, v in params.items() if n not in LABELS]
    head = "<tr><th>input</th><th>value</th></tr>"
    body = "".join(f"<tr><td>{a}</td><td>{b}</td></tr>" for a, b in rows)
    return f"<table>{head}{body}</table>"


def save_maps(maps, folder, mask=None):
    """Thumbnails of the texel maps: Base Color (and any colour map) as a linear image,
    white at 1; scalar maps through the weight colour map over their input's range.
    Returns [(name, png)]."""
    from .pbr import fit as F
    out = []
    for name in LABELS:
        if name not in maps:
            continue
        a = np.asarray(maps[name], np.float64)
        png = f"pbr_{name}.png"
        if a.ndim == 3:
            save_rgb(folder / png, np.where(mask[..., None], a, 1.0) if mask is not None else a, 1.0)
        else:
            lo, hi = F.PARAMS[name][1], F.PARAMS[name][2]
            save_scalar(folder / png, np.where(mask, a, np.nan) if mask is not None else a,
                        hi, WEIGHT_CMAP, vmin=0.0 if name.endswith("roughness") else lo)
        out.append((name, png))
    return out


def pbr_section(tree, folder):
    """(html) of the Principled section for a tree with a fit (tree.pbr); the sphere and
    map PNGs go into `folder`."""
    s = fit_summary(tree.pbr)
    cards = []
    for t, (basis, rec) in enumerate(zip(tree.bases, s["bases"])):
        tab, fit = f"pbr_tabular_{t:02d}.png", f"pbr_fit_{t:02d}.png"
        save_image(folder / tab, tabular_sphere(basis, rec.get("gain")))
        save_image(folder / fit, principled_sphere(rec["params"]))
        err = (f"fit error: relative RMS {rec['rel_rms']:.4f}, RMS {rec['rms']:.4g} 1/sr "
               f"(f_r, confidence- and cosine-weighted) on {rec['n_cells']} measured cells"
               + ("; a coat was tried" if rec.get("coat_tried") else "")
               + (" (the table at the scale the fit used, gain "
                  + ", ".join(f"{g:.3g}" for g in rec["gain"]) + ")" if rec.get("gain") else ""))
        cards.append('<div class="card"><div class="material">'
                     + img(tab, f"tabular basis {t} on a lit sphere", width=SPHERE)
                     + img(fit, f"Principled fit of basis {t} on the same sphere", width=SPHERE)
                     + f'</div><p class="small"><b>basis {t}</b>: tabular (left), Principled '
                       f"fit (right). {esc(err)}</p>" + params_table(rec["params"]) + "</div>")
    maps = save_maps(s["maps"], folder, tree.mask)
    strip = "".join(f"<figure>{img(png, f'{LABELS[n]} map', 'px', 128)}<figcaption class='small'>"
                    f"{esc(LABELS[n])} (<code>pbr/{esc(n)}.exr</code>)</figcaption></figure>"
                    for n, png in maps)
    note = ('<p class="note">What the PBR shading in Blender renders: Blender\'s Principled BSDF '
            f"({esc(s['distribution'])}) fitted to each tabular basis BRDF on the grid cells "
            f"the capture measured (cells: {esc(s['source'])}), then per texel "
            + (METHODS.get(s["method"]) or f"the {esc(s['method'])} method") + " "
            "(<code>pbr/params.json</code>; docs/capture-format.md describes it). Both spheres: "
            "the same light from the upper left, seen from the front, the same tone map; "
            "the fit is shown as it was fitted, the mean of both orders of the light and "
            "view directions (the table holds both in one cell).</p>")
    maps_html = (f"<h3>Texel maps</h3><div class='grid'>{strip}</div>"
                 '<p class="note">Colour maps: linear, shown sRGB-encoded with white at 1. '
                 "Scalar maps: the colour map runs over the input's range (roughness from 0, "
                 "Anisotropic Rotation from 0 to 0.5, a half turn).</p>") if maps else ""
    return note + f'<div class="grid">{"".join(cards)}</div>' + maps_html


__all__ = ["fit_summary", "pbr_section", "principled_brdf", "principled_sphere", "tabular_basis",
           "tabular_sphere"]
