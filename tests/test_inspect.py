"""`python -m ist_addon inspect`: summary figures, --json, --plot, memory, errors."""

import argparse
import json
import tracemalloc

import numpy as np
import OpenImageIO as oiio
import pytest

from capture_fixtures import (H, W, default_entries, listing, ramp, run_inspect, write_capture,
                              write_diligent, write_oiio)
from ist_addon import inspect_cmd
from ist_addon.capture import load_capture


def _png_capture(tmp_path):
    """3 images, 16-bit PNG, 5 saturated channels in all, a mask with 8 texels out."""
    es = default_entries(n=3, ext="png")
    imgs = {}
    for i, e in enumerate(es):
        a = (ramp() * 30000).astype(np.uint16)
        imgs[e["file"]] = a
    imgs[es[0]["file"]][0, 0, :] = 65535
    imgs[es[2]["file"]][5, 7, 1:] = 65535
    d = write_capture(tmp_path / "cap", entries=es, images=imgs, manifest_extra={"mask": "mask.png"})
    m = np.full((H, W), 255, np.uint8)
    m[:, 0] = 0
    m[0, 1:3] = 0
    write_oiio(d / "mask.png", m)
    return d


def test_inspect_json_figures(tmp_path):
    d = _png_capture(tmp_path)
    before = listing(tmp_path)
    proc = run_inspect(d, "--json")
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["layout"] == "ist-capture" and s["images"] == 3 and s["resolution"] == [W, H]
    assert s["light_kind"] == "distant" and s["view_kind"] == "distant"
    assert s["saturated_channels"] == 5 and s["pixel_channels"] == 3 * H * W * 3
    assert s["saturated_fraction"] == pytest.approx(5 / (3 * H * W * 3))
    masked = H + 2
    assert s["masked_fraction"] == pytest.approx(masked / (H * W))
    # conf 0: masked texels (all channels, all images) + saturated channels inside the mask.
    # The saturated (0,0) texel is masked out; (5,7) is inside.
    zero = 3 * masked * 3 + 2
    assert s["conf_zero_fraction"] == pytest.approx(zero / (3 * H * W * 3))
    assert s["conf_mean"] == pytest.approx(1 - zero / (3 * H * W * 3))
    assert s["conf_zero_fraction_in_mask"] == pytest.approx(2 / (3 * (H * W - masked) * 3))
    lc = s["light_coverage"]
    assert lc["zenith_deg"] == pytest.approx([10, 50], abs=1e-6)
    assert lc["zenith_bands"] == {"0-15": 1, "15-30": 1, "30-45": 0, "45-60": 1, "60-75": 0, "75-90": 0}
    assert lc["azimuth_sectors"] == "3/8"           # azimuths 0, 70, 140 degrees
    assert lc["azimuth_max_gap_deg"] == pytest.approx(220)
    assert s["view_coverage"]["zenith_deg"] == pytest.approx([0, 0], abs=1e-6)
    assert listing(tmp_path) == before


def test_inspect_text_and_plot(tmp_path):
    d = _png_capture(tmp_path)
    out = tmp_path / "plots"
    out.mkdir()
    before = listing(d)
    proc = run_inspect(d, "--plot", out / "coverage.png")
    assert proc.returncode == 0, proc.stderr
    for frag in ("layout       ist-capture", "images       3", f"resolution   {W} x {H}",
                 "lights       distant", "views        distant", "light zenith  10.0 to 50.0 deg",
                 "saturated    5 of 432 pixel-channels", "masked       ", "confidence   mean"):
        assert frag in proc.stdout, proc.stdout
    assert [p.name for p in out.iterdir()] == ["coverage.png"]      # no temporary left
    inp = oiio.ImageInput.open(str(out / "coverage.png"))
    assert inp is not None and inp.spec().width > 100
    inp.close()
    assert listing(d) == before


def test_inspect_point_lights_and_diligent(tmp_path):
    es = default_entries(n=1)
    es[0]["light"] = {"position": [0.0, 0.0, 0.1]}
    es[0]["view"] = {"position": [0.0, 0.0, 0.1]}
    d = write_capture(tmp_path / "pt", entries=es)
    cap = load_capture(d)
    s = inspect_cmd.summarize(cap)
    assert s["light_kind"] == "point" and s["view_kind"] == "point"
    # Texel centres nearest to and farthest from the foot of the light (8x6 over 8x6 cm).
    near, far = np.hypot(0.005, 0.005), np.hypot(0.035, 0.025)
    assert s["light_distance_m"] == pytest.approx([np.hypot(near, 0.1), np.hypot(far, 0.1)], rel=1e-6)
    assert s["view_distance_m"] == pytest.approx(s["light_distance_m"])
    assert s["per_texel_theta_i_deg"] == pytest.approx(
        [np.degrees(np.arctan2(near, 0.1)), np.degrees(np.arctan2(far, 0.1))], rel=1e-5)
    assert s["light_view_angle_deg"][1] < 0.05
    text = inspect_cmd.format_summary(s)
    assert "light dist" in text and "theta_i" in text
    dl = write_diligent(tmp_path / "dl", n=3)
    s = inspect_cmd.summarize(load_capture(dl), pixels=False)
    assert s["layout"] == "diligent" and "pixel_channels" not in s and not s["planar"]


def test_inspect_memory_is_one_image_at_a_time(tmp_path):
    """Peak traced memory does not grow with the number of images and stays a few images."""
    size = (256, 192)

    def peak(n):
        es = default_entries(n=n)
        for e in es:
            e["light"] = {"direction": [0.1, 0.2, 0.9]}
        d = write_capture(tmp_path / f"m{n}", entries=es, size=size)
        cap = load_capture(d)
        tracemalloc.start()
        inspect_cmd.summarize(cap)
        _, pk = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return pk

    one_image = size[0] * size[1] * 3 * 4
    p2, p12 = peak(2), peak(12)
    assert p12 < 1.1 * p2 + 0.25 * one_image, (p2, p12)
    assert p12 < 4 * one_image, (p12, one_image)


def test_inspect_in_process_run_and_bad_plot(tmp_path, capsys):
    d = write_capture(tmp_path / "cap")
    ns = argparse.Namespace(capture=str(d), plot=None, json=True, no_pixels=True)
    assert inspect_cmd.run(ns) == 0
    assert json.loads(capsys.readouterr().out)["images"] == 3
    before = listing(tmp_path)
    proc = run_inspect(d, "--plot", tmp_path / "missing-folder" / "c.png")
    assert proc.returncode == 2 and "does not exist" in proc.stderr and "Traceback" not in proc.stderr
    proc = run_inspect(d, "--plot", tmp_path / "c.jpg")
    assert proc.returncode == 2 and "must name a .png" in proc.stderr
    assert listing(tmp_path) == before
