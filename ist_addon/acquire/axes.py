"""Axis map: light and view directions -> positions of the rig's GRBL axes.

A direction d (unit, sample frame, +z out of the surface) has
  azimuth   = atan2(d_y, d_x), in degrees in [0, 360)   (0 when d is the normal)
  elevation = 90 - zenith = asin(d_z), in degrees in (0, 90]
The four rig quantities are light_az, light_el, view_az, view_el. Each is driven by
one GRBL axis (X, Y, Z, A, B or C) with

  axis position (GRBL units, mm or degrees) = offset + scale * angle_in_degrees

`scale` is the axis unit per degree: 1 when GRBL's steps/mm setting ($100..) is set to
steps per degree, else e.g. mm of belt per degree of arm rotation.

Config, as a CLI string (comma-separated, `*scale` and `+offset`/`-offset` optional):

    light_az=X,light_el=Y,view_az=Z,view_el=A
    light_az=X*0.5+10,light_el=Y*-1+90,view_el=Z      # view_az fixed

or as a JSON file (path ending in .json) holding
    {"light_az": {"axis": "X", "scale": 1.0, "offset": 0.0}, "light_el": "Y", ...}

A quantity left out is not moved: every shot of the plan must then have the same value
for it (e.g. a fixed camera), otherwise the plan is refused naming the shot.
"""

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import AcquireError

QUANTITIES = ("light_az", "light_el", "view_az", "view_el")
AXES = ("X", "Y", "Z", "A", "B", "C")
DEFAULT_MAP = "light_az=X,light_el=Y,view_az=Z,view_el=A"
_ITEM = re.compile(r"^\s*(\w+)\s*=\s*([A-Za-z])\s*(?:\*\s*([-+]?[\d.]+(?:e[-+]?\d+)?))?"
                   r"\s*(?:([-+])\s*([\d.]+(?:e[-+]?\d+)?))?\s*$", re.I)


@dataclass(frozen=True)
class AxisSpec:
    axis: str
    scale: float = 1.0
    offset: float = 0.0


def direction_angles(d):
    """(azimuth, elevation) in degrees of a unit direction; azimuth 0 at the normal."""
    d = np.asarray(d, dtype=np.float64)
    el = math.degrees(math.asin(max(-1.0, min(1.0, float(d[2])))))
    if math.hypot(d[0], d[1]) < 1e-9:
        return 0.0, el
    az = math.degrees(math.atan2(d[1], d[0])) % 360.0
    return (0.0 if az >= 360.0 - 1e-9 else az), el


class AxisMap:
    def __init__(self, specs):
        self.specs = dict(specs)
        used = [s.axis for s in self.specs.values()]
        if len(set(used)) != len(used):
            raise AcquireError(f"axis map: one GRBL axis drives two quantities ({self})")
        if not self.specs:
            raise AcquireError("axis map: no quantity is mapped to an axis")

    @classmethod
    def parse(cls, text):
        """From the CLI string, or a path to a JSON file (see the module docstring)."""
        text = str(text).strip()
        if text.endswith(".json"):
            return cls._from_json(Path(text))
        specs = {}
        for item in filter(None, (t.strip() for t in text.split(","))):
            m = _ITEM.match(item)
            if not m:
                raise AcquireError(f"axis map: cannot read {item!r}; expected e.g. 'light_az=X', "
                                   f"'light_el=Y*2.5+10'")
            name, axis, scale, sign, off = m.groups()
            offset = float(off) * (-1 if sign == "-" else 1) if off else 0.0
            specs[name] = cls._spec(name, axis, float(scale) if scale else 1.0, offset, "axis map")
        return cls(specs)

    @classmethod
    def _from_json(cls, path):
        try:
            obj = json.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise AcquireError(f"{path}: cannot read the axis map ({exc.strerror or exc})") from None
        except json.JSONDecodeError as exc:
            raise AcquireError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
        if not isinstance(obj, dict):
            raise AcquireError(f"{path}: the axis map must be a JSON object")
        specs = {}
        for name, v in obj.items():
            if isinstance(v, str):
                v = {"axis": v}
            if not isinstance(v, dict) or "axis" not in v:
                raise AcquireError(f"{path}, '{name}': expected an axis letter or "
                                   f"{{\"axis\": \"X\", \"scale\": 1, \"offset\": 0}}")
            specs[name] = cls._spec(name, v["axis"], v.get("scale", 1.0), v.get("offset", 0.0),
                                    f"{path}, '{name}'")
        return cls(specs)

    @staticmethod
    def _spec(name, axis, scale, offset, where):
        if name not in QUANTITIES:
            raise AcquireError(f"{where}: unknown quantity {name!r}; use {', '.join(QUANTITIES)}")
        axis = str(axis).upper()
        if axis not in AXES:
            raise AcquireError(f"{where}: '{name}' maps to {axis!r}, not a GRBL axis ({' '.join(AXES)})")
        for label, x in (("scale", scale), ("offset", offset)):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise AcquireError(f"{where}: {label} of '{name}' must be a finite number, got {x!r}")
        if scale == 0:
            raise AcquireError(f"{where}: scale of '{name}' must not be 0")
        return AxisSpec(axis, float(scale), float(offset))

    def __str__(self):
        parts = []
        for q in QUANTITIES:
            if q in self.specs:
                s = self.specs[q]
                parts.append(f"{q}={s.axis}*{s.scale:g}{s.offset:+g}")
        return ",".join(parts)

    @staticmethod
    def angles(shot):
        la, le = direction_angles(shot.light)
        va, ve = direction_angles(shot.view)
        return {"light_az": la, "light_el": le, "view_az": va, "view_el": ve}

    def positions(self, shot):
        """{axis letter: position} for a plan shot, in GRBL units."""
        a = self.angles(shot)
        return {s.axis: s.offset + s.scale * a[q] for q, s in self.specs.items()}

    def check_plan(self, plan):
        """Refuse a plan that varies a quantity no axis drives (naming the first such shot)."""
        fixed = [q for q in QUANTITIES if q not in self.specs]
        if not fixed or not plan.shots:
            return
        first = self.angles(plan.shots[0])
        for shot in plan.shots[1:]:
            a = self.angles(shot)
            for q in fixed:
                diff = abs(a[q] - first[q])
                if q.endswith("_az"):
                    diff = min(diff, 360.0 - diff)
                    # azimuth is meaningless at the normal
                    d = shot.light if q.startswith("light") else shot.view
                    d0 = plan.shots[0].light if q.startswith("light") else plan.shots[0].view
                    if d[2] > 1 - 1e-9 and d0[2] > 1 - 1e-9:
                        diff = 0.0
                if diff > 1e-3:
                    raise AcquireError(
                        f"{plan.path}, shot {shot.index}: {q} is {a[q]:.3f} degrees but shot 0 has "
                        f"{first[q]:.3f} and the axis map ({self}) drives no axis for {q}")


def gcode_move(positions, feed=None, decimals=3):
    """One absolute-move block: 'G90 G0 X.. Y..' (rapid) or 'G90 G1 X.. F..' (feed)."""
    words = [f"{ax}{round(positions[ax], decimals) + 0.0:.{decimals}f}"
             for ax in AXES if ax in positions]
    if feed is None:
        return "G90 G0 " + " ".join(words)
    return "G90 G1 " + " ".join(words) + f" F{feed:g}"
