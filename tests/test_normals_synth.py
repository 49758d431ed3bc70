"""The Section 5 fit on a capture written by ist_addon.synth (embossed normal map,
swirling tangents, GGX + Fresnel materials that a Ward lobe only approximates, and the
brushed-metal Ward material), read back from disk through load_capture."""

import time

import numpy as np
import pytest

from ist_addon.capture import load_capture
from ist_addon.imageio import read_pixels
from ist_addon.normals import angular_error, fit_ward, gather_samples, tangent_error
from ist_addon.synth.generator import make_capture


@pytest.fixture(scope="module")
def synth_capture(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "cap"
    make_capture(out, preset="demo", size=32, n_images=160, seed=1, normals=True,
                 anisotropic=True, noise=0.01)
    cap = load_capture(out)
    smp = gather_samples(cap)
    truth = {name: read_pixels(out / "truth" / f"{name}.exr").rgb.reshape(-1, 3)[smp.index]
             .astype(np.float64) for name in ("normals", "tangents")}
    masks = sorted((out / "truth" / "masks").glob("*.exr"))
    weights = np.stack([read_pixels(m).rgb[..., 0].reshape(-1)[smp.index] for m in masks], 1)
    return smp, truth, weights


def test_synth_normals_and_brushed_tangents(synth_capture):
    smp, truth, weights = synth_capture
    n_true = truth["normals"]
    tilt = np.degrees(np.arccos(np.clip(n_true[:, 2], -1, 1)))
    assert tilt.max() > 5
    t0 = time.perf_counter()
    fit = fit_ward(smp, tangent_axis="narrow")     # brushed_metal: tangent = narrow axis
    print(f"\nsynth {smp.shape} x {smp.n_images}: fit {time.perf_counter() - t0:.1f} s")
    e = np.degrees(angular_error(fit.normal, n_true))
    print(f"normal error mean {e.mean():.2f} deg (true tilt mean {tilt.mean():.2f})")
    assert e.mean() < 3.0
    brushed = weights[:, -1] > 0.9                 # the last material is brushed_metal
    assert brushed.sum() > 50
    te = np.degrees(tangent_error(fit.tangent, truth["tangents"], n_true))
    print(f"brushed metal (alpha ratio 3.75): normal {e[brushed].mean():.3f} deg, "
          f"tangent {te[brushed].mean():.3f} deg (mod 180)")
    assert te[brushed].mean() < 10.0
    assert np.all(fit.alpha_x[brushed] <= fit.alpha_y[brushed])


def test_ignoring_grazing_samples_helps_on_fresnel_materials(synth_capture):
    smp, truth, weights = synth_capture
    sub = np.random.default_rng(0).choice(smp.n_texels, 300, replace=False)
    part = smp.take(sub)
    e = {a: np.degrees(angular_error(fit_ward(part, max_angle=a).normal,
                                     truth["normals"][sub])).mean()
         for a in (None, np.radians(65))}
    print(f"\nmean normal error, all samples {e[None]:.2f} deg; within 65 degrees "
          f"{e[np.radians(65)]:.2f} deg")
    assert e[np.radians(65)] < 0.7 * e[None]
