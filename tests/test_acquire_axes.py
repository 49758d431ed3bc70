"""Axis map: directions -> GRBL axis positions and the G-code of a move."""

import json

import numpy as np
import pytest

from ist_addon.acquire.axes import AxisMap, direction_angles, gcode_move
from ist_addon.acquire.errors import AcquireError
from ist_addon.acquire.plan import Shot, make_plan, plan_from_dict


def shot(light, view, i=0):
    l, v = np.array(light, float), np.array(view, float)
    return Shot(i, l / np.linalg.norm(l), v / np.linalg.norm(v))


def test_direction_angles():
    assert direction_angles([0, 0, 1]) == (0.0, 90.0)
    az, el = direction_angles([0.0, -0.6, 0.8])
    assert az == pytest.approx(270.0) and el == pytest.approx(53.130102, abs=1e-5)
    az, el = direction_angles([-np.sqrt(0.5), 0.0, np.sqrt(0.5)])
    assert az == pytest.approx(180.0) and el == pytest.approx(45.0)


def test_default_map_positions_and_gcode():
    m = AxisMap.parse("light_az=X,light_el=Y,view_az=Z,view_el=A")
    s = shot([0.0, 0.6, 0.8], [-np.sqrt(0.5), 0, np.sqrt(0.5)])
    pos = m.positions(s)
    assert pos == pytest.approx({"X": 90.0, "Y": 53.130102, "Z": 180.0, "A": 45.0})
    assert gcode_move(pos) == "G90 G0 X90.000 Y53.130 Z180.000 A45.000"
    assert gcode_move(pos, feed=1200) == "G90 G1 X90.000 Y53.130 Z180.000 A45.000 F1200"


def test_scale_offset_and_unmapped():
    m = AxisMap.parse("light_az=A*0.5+10, light_el=Y*-2-5, view_el=Z")
    s = shot([0.0, 0.6, 0.8], [0, 0, 1])
    pos = m.positions(s)
    assert pos == pytest.approx({"A": 10 + 45.0, "Y": -5 - 2 * 53.130102, "Z": 90.0})
    # axes in GRBL's order, never -0.000
    assert gcode_move({"A": 1.0, "X": -0.0001}) == "G90 G0 X0.000 A1.000"


def test_json_axis_map(tmp_path):
    p = tmp_path / "rig.json"
    p.write_text(json.dumps({"light_az": {"axis": "x", "scale": 2.0, "offset": 1.0},
                             "light_el": "Y"}))
    m = AxisMap.parse(str(p))
    assert m.positions(shot([1, 0, 1], [0, 0, 1])) == pytest.approx({"X": 1.0, "Y": 45.0})


@pytest.mark.parametrize("text, words", [
    ("light_az=X,light_el=X", "two quantities"),
    ("light_az=Q", "not a GRBL axis"),
    ("lamp_az=X", "unknown quantity"),
    ("light_az=X*0", "must not be 0"),
    ("light_az X", "cannot read"),
    ("", "no quantity"),
])
def test_bad_axis_maps(text, words):
    with pytest.raises(AcquireError, match=words):
        AxisMap.parse(text)


def test_plan_varying_an_unmapped_quantity_is_refused():
    plan = plan_from_dict(make_plan(3, 2, seed=0), "p.json")
    AxisMap.parse("light_az=X,light_el=Y,view_az=Z,view_el=A").check_plan(plan)
    with pytest.raises(AcquireError, match=r"p.json, shot 2: view_az .* drives no axis"):
        AxisMap.parse("light_az=X,light_el=Y,view_el=A").check_plan(plan)
    fixed = plan_from_dict({"format": "ist-plan", "version": 1, "shots": [
        {"light": [0.6, 0, 0.8], "view": [0, 0, 1]}, {"light": [0, 0.6, 0.8], "view": [0, 0, 1]}]})
    AxisMap.parse("light_az=X,light_el=Y").check_plan(fixed)   # fixed overhead camera: fine
