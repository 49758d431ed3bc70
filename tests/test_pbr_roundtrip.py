"""tools/roundtrip_pbr.py (issue 12, "Measured"): virtual gantry -> decompose -> pbr ->
the PBR material in Cycles, (a) under the key light at held-out directions beside the
exact tree, (b) under a sky, two point lights and an occluding cube with the key light
off, and the fitted parameters against truth/materials.json.

A small run (20x20 texels, 8 x 16 training shots, 2 x 3 held-out, seed 0) in a fresh
process with bpy. The gates sit on what that run reaches, with margin; the figures are
printed (see the report for the 32x32 `make bench-pbr` ones).
"""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# What the 20x20 run of this test reached (mu = 100, the default since issue 15; the
# figures with mu = 10 in brackets): (a) PBR 0.155 vs exact 0.121, ratio 1.28 (0.343 vs
# 0.455; goal 1.5), median shot 0.13 (0.29); (b) 0.0955 (0.241; the 5% goal is NOT met;
# noise floor 0.032); against the truth, metallic off by at most 0.09 (brass 0.95; was
# 0.82), base colour by up to 0.08 (0.20); roughness of glaze and brass by 0.02, of the
# terracotta by 0.22 (0.43 for 0.65; it was 0.65): the sparsity term gives a texel's
# dominant basis part of its other materials' look, and the soft masks put terracotta next
# to the sharper glaze. The gates sit above these with margin.
GATE_A_RATIO = 1.5
GATE_A_MEDIAN = 0.25
GATE_B = 0.15
GATE_METALLIC = 0.15
GATE_ROUGH = {"terracotta": 0.3, "blue glaze": 0.05, "brass": 0.05}
GATE_COLOUR = 0.12
pytestmark = [pytest.mark.blender,
              pytest.mark.skipif(importlib.util.find_spec("bpy") is None,
                                 reason="needs the bpy module")]


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    base = tmp_path_factory.mktemp("rt_pbr")
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "roundtrip_pbr.py"), "--size", "20",
                           "--views", "8", "--lights", "16", "--holdout-views", "2",
                           "--holdout-lights", "3", "--scene-samples", "64", "--quiet",
                           "--json", str(base / "f.json")],
                          cwd=ROOT, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    print("\n" + proc.stdout)
    return json.loads((base / "f.json").read_text())


def test_heldout_key_light(figures):
    fa = figures["heldout_key_light"]
    assert fa["pbr"]["relative"] <= GATE_A_RATIO * fa["exact"]["relative"]
    assert fa["pbr"]["median_shot_relative"] <= GATE_A_MEDIAN


def test_any_light_scene(figures):
    fb = figures["any_light"]
    assert fb["pbr_min_texel"] > 0                       # lit with the key light off
    assert fb["noise_floor"] < fb["pbr_vs_original"]
    assert fb["pbr_vs_original"] <= GATE_B


def test_parameters_against_truth(figures):
    by = {p["material"]: p for p in figures["parameters"]}
    assert set(by) == {"terracotta", "blue glaze", "brass"}
    for p in by.values():
        assert p["r"] > 0.95
        assert abs(p["maps_median"]["metallic"] - p["true"]["metallic"]) <= GATE_METALLIC
        assert abs(p["maps_median"]["roughness"] - p["true"]["roughness"]) <= GATE_ROUGH[p["material"]]
        assert max(abs(a - b) for a, b in zip(p["maps_median"]["base_color"],
                                              p["true"]["base_color"])) <= GATE_COLOUR
