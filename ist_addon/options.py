"""The option table of `decompose`, `plan` and `capture`: one field per option.

Each field of DecomposeOptions, PlanOptions and CaptureOptions carries, in its
metadata, everything the three front ends need: the command-line flag, the type, the
choices (Blender enum items), the accepted range, the default and the help text
(also the Blender description). From it come

    validate()             a checked copy, or one ISTError naming the option
    add_arguments(parser)  the argparse options of the command
    from_args(namespace)   the options a parsed command line gives
    to_argv()              the command-line flags that give these options back
    specs()                the rows of the table; operators/props.py builds its
                           Blender properties from them (names, ranges, enum items)

Standard library only: the Blender operators import this module when the extension
is enabled, long before numpy is loaded.

"auto" has one spelling end to end: the string 'auto' (`--terms auto`, the Blender
enum item 'auto', `DecomposeOptions(terms='auto')`). A blank string option (axis map,
incoming pattern) means its default.
"""

import math
from dataclasses import dataclass, field, fields, replace
from typing import Optional

from .errors import ISTError

AUTO = "auto"
MAX_TERMS = 12          # the largest K anywhere (Blender enum, --terms, --max-terms)
# The gantry axis map of a new scene and of `capture` without --axis-map
# (ist_addon.acquire.axes.DEFAULT_MAP; a test keeps them equal).
DEFAULT_AXIS_MAP = "light_az=X,light_el=Y,view_az=Z,view_el=A"


@dataclass(frozen=True)
class Spec:
    """One row of the table: a field and how each front end spells it."""

    name: str               # the dataclass field, the argparse dest, the tree.json key
    kind: str               # 'int' | 'float' | 'str' | 'bool' | 'enum' | 'count_or_auto'
    default: object
    help: str
    label: str              # the Blender property's name
    flag: Optional[str] = None   # '--max-terms' ('--no-pbr': a bool that is on by default);
                                 # None: not on the command line (Python only)
    choices: tuple = ()     # ((value, label, description), ...) of an enum
    range: tuple = (None, None)   # inclusive (min, max); None: unbounded
    max_open: bool = False  # the max itself is excluded
    prop: Optional[str] = None   # the Blender property; None: not in the panel
    soft_max: Optional[float] = None   # Blender slider end
    subtype: str = ""       # Blender subtype; 'ANGLE': the table holds degrees, Blender radians
    unit: str = ""          # Blender unit
    required: bool = False  # the command line demands it (the default is the panel's)
    blank_default: bool = False   # a blank string stands for the default

    @property
    def values(self):
        """The accepted values of an enum (or of a count_or_auto: 'auto', then lo..hi)."""
        if self.kind == "count_or_auto":
            return (AUTO,) + tuple(range(self.range[0], self.range[1] + 1))
        return tuple(c[0] for c in self.choices)

    def enum_items(self):
        """Blender EnumProperty items ((identifier, name, description), ...)."""
        if self.kind == "count_or_auto":
            return (self.choices[0],) + tuple(
                (str(k), str(k), f"{k} {'term' if k == 1 else 'terms'}")
                for k in range(self.range[0], self.range[1] + 1))
        return self.choices

    def check(self, value):
        """The value converted to the field's type; ISTError naming the option if bad."""
        name = self.name
        if self.kind in ("enum", "count_or_auto") and value == AUTO and AUTO in self.values:
            return AUTO
        if self.kind == "enum":
            if value not in self.values:
                raise ISTError(f"{name} must be one of {', '.join(self.values)}; got {value!r}")
            return value
        if self.kind == "bool":
            if not isinstance(value, bool):
                raise ISTError(f"{name} must be true or false, got {value!r}")
            return value
        if self.kind == "str":
            if not isinstance(value, str):
                raise ISTError(f"{name} must be text, got {value!r}")
            return self.default if self.blank_default and not value.strip() else value
        what = ("a whole number or 'auto'" if self.kind == "count_or_auto"
                else "a whole number" if self.kind == "int" else "a number")
        try:
            if self.kind == "float":
                v = float(value)
            elif isinstance(value, float) and not value.is_integer():
                raise ValueError
            else:
                v = int(value)
        except (TypeError, ValueError, OverflowError):
            raise ISTError(f"{name} must be {what}, got {value!r}") from None
        if isinstance(value, bool) or not math.isfinite(v):
            raise ISTError(f"{name} must be {what}, got {value!r}")
        lo, hi = self.range
        if (lo is not None and v < lo) or (hi is not None and (v >= hi if self.max_open else v > hi)):
            raise ISTError(f"{name} must be {_describe_range(lo, hi, self.max_open)}, got {v!r}")
        return v


def _describe_range(lo, hi, max_open):
    if hi is None:
        return f">= {lo:g}"
    if lo is None:
        return f"{'<' if max_open else '<='} {hi:g}"
    return f"in [{lo:g}, {hi:g})" if max_open else f"between {lo:g} and {hi:g}"


def option(default, help, label, kind=None, **spec):
    """A dataclass field whose metadata is its row of the table (`name` is filled in later)."""
    if kind is None:
        kind = {bool: "bool", int: "int", float: "float", str: "str"}[type(default)]
    return field(default=default, metadata={"spec": dict(kind=kind, help=help, label=label, **spec)})


def _cli_text(value):
    if isinstance(value, float):
        return repr(value)
    return str(value)


class _Table:
    """validate / add_arguments / from_args / to_argv / specs for a dataclass of option()s."""

    @classmethod
    def specs(cls):
        """The rows of the table, in field order."""
        if "_specs" not in cls.__dict__:
            cls._specs = tuple(Spec(name=f.name, default=f.default, **f.metadata["spec"])
                               for f in fields(cls))
        return cls._specs

    @classmethod
    def spec(cls, name):
        return next(s for s in cls.specs() if s.name == name)

    def validate(self):
        """A copy with every value checked and converted; ISTError names the first bad option."""
        out = replace(self, **{s.name: s.check(getattr(self, s.name)) for s in self.specs()})
        out.check_together()
        return out

    def check_together(self):
        """Rules that tie several options together (none unless a table adds them)."""

    @classmethod
    def add_arguments(cls, parser):
        """Add the command-line options of the table to an argparse parser."""
        for s in cls.specs():
            if s.flag is None:
                continue
            kw = {"dest": s.name, "help": s.help.replace("%", "%%")}   # argparse formats help
            if s.kind == "bool":         # the flag turns the default over: --x or --no-x
                kw["action"] = "store_false" if s.default else "store_true"
            else:
                kw["type"] = {"int": int, "float": float}.get(s.kind, str)
                if s.kind == "enum":
                    kw["choices"] = s.values
                if s.required:
                    kw["required"] = True
                else:
                    kw["default"] = s.default
                    kw["help"] = f"{kw['help']} (default {s.default})"
                if s.subtype == "ANGLE":
                    kw["metavar"] = "DEG"
            parser.add_argument(s.flag, **kw)
        return parser

    @classmethod
    def from_args(cls, namespace):
        """The options of a parsed command line (not validated: validate() does that)."""
        return cls(**{s.name: getattr(namespace, s.name) for s in cls.specs() if s.flag is not None})

    def to_argv(self):
        """The flags that give these options back through add_arguments' parser."""
        argv = []
        for s in self.specs():
            v = getattr(self, s.name)
            if s.flag is None:
                if v != s.default:
                    raise ValueError(f"{s.name} has no command-line flag: it cannot be passed on")
                continue
            if s.kind == "bool":
                argv += [s.flag] if v != s.default else []
            else:
                argv += [s.flag, _cli_text(float(v) if s.kind == "float" else v)]
        return argv


# ------------------------------------------------------------------ decompose

LEVELS = (("1d", "1D curves", "Deepest level: editable RGB Curves (default)"),
          ("2d", "2D maps", "Stop at 2D maps of half/difference angles"),
          ("tabular", "Tabular", "Tabular basis BRDFs (Blender cannot build nodes for this level)"))
COLOR_ON = (("brdf", "BRDF", "Colour lives in the basis BRDFs; weight maps are scalar"),
            ("weights", "Weights", "Colour lives in the weight maps"))
CURVES = (("rgb", "RGB", "Curves in RGB"), ("hsv", "HSV", "Curves in HSV"))
GRIDS = (("isotropic", "Isotropic", "theta_h x theta_d x phi_d grid; trees go down to 1D curves"),
         ("anisotropic", "Anisotropic", "Parabolic map of the half vector (brushed or woven "
                                        "materials); trees stop at 2D maps"))
NORMALS = (("auto", "Auto", "Per-texel normal and tangent maps when the sample is not planar"),
           ("on", "On", "Estimate a normal and tangent per texel (embossed or curved samples)"),
           ("off", "Off", "Flat sample: one frame for every texel"))
TANGENT_AXIS = (("wide", "Wide Lobe Axis", "Tangent along the wider axis of the highlight"),
                ("narrow", "Narrow Lobe Axis", "Tangent along the narrower axis (brushed metal: "
                                               "the brushing direction)"))
TERMS_AUTO = (AUTO, "Auto", "Held-out error chooses K (1 to max_terms, Section 4.2.2 fits)")


@dataclass
class DecomposeOptions(_Table):
    """The user's choices for the tree (`decompose --help` lists them; Sections 3-5).

    The field order and names are those of tree.json's "options" (decompose() stores
    asdict() of the validated copy)."""

    terms: object = option(
        AUTO, "Number of basis materials K (1 to 12), or 'auto': the smallest K after which one "
              "more term lowers the held-out error by less than 20%", "Terms",
        kind="count_or_auto", flag="--terms", choices=(TERMS_AUTO,), range=(1, MAX_TERMS), prop="terms")
    levels: str = option("1d", "Deepest level of the tree: 1d (editable curves), 2d (maps) or "
                               "tabular", "Levels", kind="enum", flag="--levels", choices=LEVELS,
                         prop="levels")
    color_on: str = option("brdf", "Where colour lives: in the basis BRDFs (scalar weight maps) or "
                                   "in the weight maps", "Color On", kind="enum", flag="--color-on",
                           choices=COLOR_ON, prop="color_on")
    curves: str = option("rgb", "Colour space of the 1D curves", "Curves", kind="enum",
                         flag="--curves", choices=CURVES, prop="curves")
    lam: float = option(100.0, "Sparsity weight lambda, in units of var(V) (Section 4.2.2)",
                        "Sparsity (lambda)", flag="--lam", range=(0.0, None), soft_max=1000.0,
                        prop="lam")
    # mu = lam by default: with mu < lam the sparsity term outweighs the sum-to-one term, the
    # rows of W sum to ~0.75, and the energy-bounded bases cannot carry a bright material's
    # highlight, which leaks into the others (README, "Sparsity and sum to one").
    mu: float = option(100.0, "Weights-sum-to-one weight mu, in units of var(V) (Section 4.2.2)",
                       "Sum to One (mu)", flag="--mu", range=(0.0, None), soft_max=1000.0, prop="mu")
    seed: int = option(0, "Random seed of the factorization", "Seed", flag="--seed",
                       range=(0, None), prop="seed")
    max_terms: int = option(5, "Largest K that terms 'auto' tries", "Max Terms",
                            flag="--max-terms", range=(1, MAX_TERMS))
    grid: str = option("isotropic", "BRDF grid: isotropic (theta_h, theta_d, phi_d), or anisotropic "
                                    "(w_h on a 64x64 parabolic map; the tree stops at the 2D level)",
                       "BRDF Grid", kind="enum", flag="--grid", choices=GRIDS, prop="grid")
    normals: str = option("auto", "Per-texel normal and tangent maps from a Ward fit (Tree 3, "
                                  "Section 5); auto: when the sample is not planar", "Normal Maps",
                          kind="enum", flag="--normals", choices=NORMALS, prop="normals")
    # 0 by default (issue 16): on the synthetic embossed captures measured the refinements
    # lowered the fit error and raised the normal error (128x128 x 400: 0.63 -> 0.78 deg in 3;
    # a 128x128 crop of the 512x512 x 2,000 bench-scale capture: 0.40 -> 1.02 -> 1.16 deg)
    normal_iterations: int = option(
        0, "Section 5 refinements of the frames against the factored bases after the Ward fit, "
           "until the error stops falling (0: the Ward fit's frames)", "Normal Iterations",
        flag="--normal-iterations", range=(0, 20), prop="normal_iterations")
    normal_tol: float = option(0.01, "Stop refining when one refinement lowers the error by less "
                                     "than this (relative)", "Normal Tolerance",
                               range=(0.0, 1.0), max_open=True)
    tangent_axis: str = option("wide", "Ward-fit tangent along the wider lobe axis, or the narrower "
                                       "one (brushed metal: along the brushing)", "Tangent Axis",
                               kind="enum", flag="--tangent-axis", choices=TANGENT_AXIS,
                               prop="tangent_axis")
    n_columns: int = option(50, "Subsampled matrix columns per texel (Section 4.4.2)", "Columns",
                            range=(1, None))
    n_rows: int = option(100, "Full matrix rows for the tabular bases (Section 4.4.2)", "Rows",
                         range=(1, None))
    conf_floor: float = option(0.05, "Confidence kept for push-pull-filled cells (Section 4.4.1)",
                               "Confidence Floor", range=(0.0, 1.0))
    pbr: bool = option(True, "Fit Blender's Principled BSDF to the bases at the end and write it "
                             "into the tree (pbr/: per-basis parameters, texel maps)", "PBR Fit",
                       flag="--no-pbr", prop="pbr")
    # Where the run computes, not what (RUN_ONLY: never in tree.json; blocks.runner_for).
    scheduler: str = option("none", "Where the per-texel work runs, block by block: "
                                    "none (this process), processes (a pool of --workers local "
                                    "processes: every CPU of this machine), local (a Dask "
                                    "LocalCluster of --workers processes) or tcp://HOST:PORT (a running Dask "
                                    "scheduler; the capture must be on storage every worker "
                                    "sees). The tree is the same", "Scheduler",
                            flag="--scheduler", blank_default=True)
    workers: int = option(2, "Worker processes of --scheduler local or processes", "Workers",
                          flag="--workers", range=(1, None))

    def check_together(self):
        """lam > 0 needs mu > 0: the sparsity term alone has no minimum (factor.acls.check_scale
        says why), so the run is refused before it starts, not after the matrix is built."""
        if self.lam > 0 and self.mu == 0:
            raise ISTError(f"mu = 0 with lam = {self.lam:g}: without the sum-to-one term the "
                           "sparsity term has no minimum and the weights collapse to zero "
                           "(Section 4.2.2); give mu > 0 (default 100) or lam = 0 (plain ACLS)")


# Options that say where a decomposition runs, not what it computes: the tree must not
# depend on them, so decompose.shade_tree leaves them out of tree.json.
RUN_ONLY = ("scheduler", "workers")


# ------------------------------------------------------------------ plan

@dataclass
class PlanOptions(_Table):
    """`plan`: the light and view directions of a capture (angles in degrees, Section 3)."""

    views: int = option(8, "Number of camera directions", "Views", flag="--views", range=(1, None),
                        soft_max=64, required=True, prop="views")
    lights: int = option(16, "Light directions per view", "Lights", flag="--lights", range=(1, None),
                         soft_max=256, required=True, prop="lights")
    max_zenith: float = option(75.0, "No light or camera beyond this zenith angle", "Max Zenith",
                               flag="--max-zenith", range=(1.0, 89.0), subtype="ANGLE",
                               prop="max_zenith")
    seed: int = option(0, "Random seed of the plan", "Seed", flag="--seed", range=(0, None),
                       prop="plan_seed")
    dense_fraction: float = option(0.5, "Share of each view's lights placed in the mirror and "
                                        "back-scatter lobes (Section 3)", "Dense Fraction",
                                   flag="--dense-fraction", range=(0.0, 1.0), subtype="FACTOR",
                                   prop="dense_fraction")
    lobe: float = option(20.0, "Half-angle of the densified lobes", "Lobe", flag="--lobe",
                         range=(1.0, 90.0), subtype="ANGLE", prop="lobe")
    min_separation: float = option(5.0, "Smallest angle between light and camera (below the lobe)",
                                   "Min Separation", flag="--min-separation", range=(0.0, 90.0),
                                   subtype="ANGLE", prop="min_separation")


# ------------------------------------------------------------------ capture

COLOR_SPACES = (("linear", "Linear", "Images hold linear radiance (raw/EXR)"),
                ("srgb", "sRGB", "Images are sRGB-encoded (camera JPEG/PNG)"))


@dataclass
class CaptureOptions(_Table):
    """`capture`: how the gantry, the camera trigger and the image pick-up run. The port,
    plan, folders and trigger command are operands of the command, not options."""

    baud: int = option(115200, "Serial baud rate of the gantry controller", "Baud", flag="--baud",
                       range=(300, 4000000), prop="baud")
    axis_map: str = option(DEFAULT_AXIS_MAP, "quantity=AXIS[*scale][+offset],... for light_az, "
                                             "light_el, view_az, view_el, or a .json file; blank: "
                                             "the default", "Axis Map", flag="--axis-map",
                           blank_default=True, prop="axis_map")
    no_home: bool = option(False, "Do not home ($H) before the first shot (a rig without limit "
                                  "switches)", "No Homing", flag="--no-home", prop="no_home")
    incoming_pattern: str = option("*", "Glob of the image files to pick up; blank: *", "Pattern",
                                   flag="--incoming-pattern", blank_default=True,
                                   prop="incoming_pattern")
    feed: float = option(0.0, "Feed rate of G1 moves (units/min); 0: G0 rapids", "Feed",
                         flag="--feed", range=(0.0, None), prop="feed")
    timeout: float = option(10.0, "Time for one G-code reply or status report (s)", "Reply Timeout",
                            flag="--timeout", range=(0.1, None), unit="TIME_ABSOLUTE", prop="timeout")
    move_timeout: float = option(120.0, "Time for a move to reach Idle (s)", "Move Timeout",
                                 flag="--move-timeout", range=(0.1, None), unit="TIME_ABSOLUTE",
                                 prop="move_timeout")
    home_timeout: float = option(120.0, "Time for homing ($H) to finish (s)", "Home Timeout",
                                 flag="--home-timeout", range=(0.1, None), unit="TIME_ABSOLUTE",
                                 prop="home_timeout")
    image_timeout: float = option(30.0, "Time for the new image to arrive after the trigger (s)",
                                  "Image Timeout", flag="--image-timeout", range=(0.1, None),
                                  unit="TIME_ABSOLUTE", prop="image_timeout")
    trigger_timeout: float = option(30.0, "Time limit of a shell trigger command (s)",
                                    "Trigger Timeout", flag="--trigger-timeout", range=(0.1, None),
                                    unit="TIME_ABSOLUTE", prop="trigger_timeout")
    stable: float = option(0.5, "A new file is complete once its size stays the same this long (s)",
                           "Stable After", flag="--stable", range=(0.0, None), unit="TIME_ABSOLUTE",
                           prop="stable")
    poll: float = option(0.1, "Status poll interval (s)", "Status Poll", flag="--poll",
                         range=(0.005, None), unit="TIME_ABSOLUTE", prop="poll")
    color_space: str = option("linear", "Encoding of the camera's images", "Color Space",
                              kind="enum", flag="--color-space", choices=COLOR_SPACES,
                              prop="color_space")
    registered: bool = option(False, "The rig delivers images registered on the sample plane (a "
                                     "fixed telecentric camera, or a tethering step that "
                                     "reprojects): write \"rectified\": true; otherwise the "
                                     "photographs are a raw capture for `rectify`",
                              "Registered Images", flag="--registered", prop="registered")


COMMANDS = {"decompose": DecomposeOptions, "plan": PlanOptions, "capture": CaptureOptions}

__all__ = ["AUTO", "COMMANDS", "RUN_ONLY", "CaptureOptions", "DecomposeOptions", "PlanOptions",
           "Spec"]
