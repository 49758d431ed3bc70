"""One option table (ist_addon/options.py) for decompose, plan and capture.

Every field of every command: the real parser of `python -m ist_addon`, the real Blender
properties (operators/props.py registered in bpy 5.0.1) and to_argv() (also through
operators/job.py's command lines) agree on names, defaults, choices and ranges, and
to_argv -> parse -> from_args gives the options back. A change to any one of them alone
fails here.
"""

import argparse
import json
import math
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

import ext_package
from blender_driver import PRELUDE, run_driver
from ist_addon import options
from ist_addon.cli import build_parser
from ist_addon.errors import ISTError

ROOT = Path(__file__).resolve().parents[1]
jobmod = ext_package.load("job")
TABLES = options.COMMANDS            # command -> its dataclass

# What each command takes besides its table (paths, output control), and the values
# parse_args needs for them.
OPERANDS = {
    "decompose": ({"capture", "out", "progress", "force"}, ["cap", "-o", "x.ist"]),
    "plan": ({"out", "plot", "force"}, ["--out", "plan.json"]),
    "capture": ({"port", "plan", "out", "trigger_cmd", "incoming", "name", "size_m",
                 "light_intensity", "exposure", "target", "camera", "progress"},
                ["--port", "p", "--plan", "a.json", "--out", "o", "--trigger-cmd", "t", "--incoming", "i"]),
}
# Blender properties that are not options of a command (paths, panel state, import settings).
NOT_OPTIONS = {
    "ist_settings": {"capture_path", "pack_images", "size_m", "use_selected", "mark_asset", "shading"},
    "ist_capture": {"plan_path", "plan_plot", "out_dir", "show_advanced", "rectify_texels"},
    "machine": {"port", "port_override", "trigger_cmd", "incoming_dir", "bl_idname"},
    "import_capture": {"filepath", "filter_glob", "pack_images", "size_m", "use_selected", "mark_asset", "shading"},
}
# ist_capture: one capture's plan (the .blend); machine: the gantry (the add-on's preferences)
GROUPS = {"ist_settings": ("decompose",), "ist_capture": ("plan",), "machine": ("capture",),
          "import_capture": ("decompose",)}


def actions(command):
    """dest -> argparse action of the command's real subparser (help excluded)."""
    parser = build_parser(command)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a for a in sub.choices[command]._actions if a.dest != "help"}


def parse(command, argv):
    return build_parser(command).parse_args([command, *OPERANDS[command][1], *argv])


def other_value(s):
    """A valid value of the field other than its default."""
    lo, hi = s.range
    if s.kind == "enum":
        return next(v for v in reversed(s.values) if v != s.default)
    if s.kind == "count_or_auto":
        return 3
    if s.kind == "bool":
        return not s.default
    if s.kind == "str":
        return s.default + ",x" if s.default != "*" else "*.exr"
    if s.kind == "int":
        return s.default + 1 if hi is None or s.default + 1 <= hi else s.default - 1
    v = s.default + 0.25 if hi is None else (s.default + hi) / 2 if hi > s.default else (lo + s.default) / 2
    assert v != s.default
    return v


def samples(cls):
    """The defaults, and every field changed at once."""
    changed = {s.name: other_value(s) for s in cls.specs() if s.flag}
    return [cls(), cls(**changed)]


# ------------------------------------------------------------------ the table and argparse

@pytest.mark.parametrize("command", TABLES)
def test_argparse_options_are_the_table_rows(command):
    cls, acts = TABLES[command], actions(command)
    flagged = [s for s in cls.specs() if s.flag]
    # every option of the command is a row of the table or a known operand
    assert set(acts) - OPERANDS[command][0] == {s.name for s in flagged}
    for s in cls.specs():
        if not s.flag:
            assert s.name not in acts, s.name
            continue
        a = acts[s.name]
        assert a.option_strings == [s.flag], s.name
        on = s.kind == "bool" and s.default is True       # a bool on by default: --no-NAME
        assert s.flag == ("--no-" if on else "--") + s.name.replace("_", "-"), s.name
        assert s.help in a.help, s.name
        if s.kind == "bool":
            want = argparse._StoreFalseAction if on else argparse._StoreTrueAction
            assert type(a) is want and a.default is s.default, s.name
            continue
        assert a.required == s.required, s.name
        assert a.default == (None if s.required else s.default), s.name
        assert a.type == {"int": int, "float": float}.get(s.kind, str), s.name
        assert a.choices == (s.values if s.kind == "enum" else None), s.name


@pytest.mark.parametrize("command", TABLES)
def test_to_argv_parse_from_args_round_trips(command):
    cls = TABLES[command]
    for opts in samples(cls):
        back = cls.from_args(parse(command, opts.to_argv()))
        assert back.validate() == opts.validate()
    if command == "decompose":       # an unchanged default parses to the very same value
        assert cls.from_args(parse(command, [])) == cls()


def test_job_command_lines_give_the_options_back():
    """operators/job.py builds its argv from the table: every field reaches the core."""
    cli = lambda o: {s.name: getattr(o, s.name) for s in type(o).specs() if s.flag}
    for o in samples(options.DecomposeOptions):
        argv = jobmod.decompose_argv("py", "cap", "x.ist", **cli(o))
        assert argv[:4] == ["py", "-m", "ist_addon", "decompose"] and argv[-2:] == ["--progress", "json"]
        a = build_parser("decompose").parse_args(argv[3:])
        assert options.DecomposeOptions.from_args(a).validate() == o.validate()
        assert (a.capture, a.out) == ("cap", "x.ist")
    for o in samples(options.CaptureOptions):
        argv = jobmod.capture_argv("py", "p", "a.json", "o", "t", "i", **cli(o))
        a = build_parser("capture").parse_args(argv[3:])
        assert options.CaptureOptions.from_args(a).validate() == o.validate()
    for o in samples(options.PlanOptions):
        kw = cli(o)
        argv = jobmod.plan_argv("py", kw.pop("views"), kw.pop("lights"), "plan.json", **kw)
        a = build_parser("plan").parse_args(argv[3:])
        assert options.PlanOptions.from_args(a).validate() == o.validate()


def test_to_argv_refuses_a_python_only_option_it_cannot_pass():
    with pytest.raises(ValueError, match="normal_tol"):
        options.DecomposeOptions(normal_tol=0.5).to_argv()


# ------------------------------------------------------------------ validate

@pytest.mark.parametrize("command", TABLES)
def test_validate_refuses_every_out_of_range_value_naming_the_option(command):
    cls = TABLES[command]
    for s in cls.specs():
        lo, hi = s.range
        bad = {"enum": ["bogus", None], "bool": ["yes", 1], "str": [3]}.get(s.kind, ["x", float("nan")])
        if lo is not None:
            bad.append(lo - 1)
        if hi is not None:
            bad.append(hi if s.max_open else hi + 1)
        if s.kind in ("int", "count_or_auto"):
            bad.append(1.5)
        for v in bad:
            with pytest.raises(ISTError, match=f"^{s.name} must be"):
                cls(**{s.name: v}).validate()
        good = cls(**{s.name: other_value(s)})
        assert good.validate() == good


def test_validate_returns_a_checked_copy_and_terms_auto_has_one_spelling():
    o = options.DecomposeOptions(terms="4", lam=50, seed="2")
    v = o.validate()
    assert v is not o and o.terms == "4" and o.lam == 50      # the caller's options stay as given
    assert (v.terms, v.lam, v.seed) == (4, 50.0, 2) and type(v.lam) is float
    assert options.DecomposeOptions(terms="auto").validate().terms == "auto"
    for spelling in (0, "0", "", None, "Auto"):
        with pytest.raises(ISTError, match="^terms must be"):
            options.DecomposeOptions(terms=spelling).validate()
    assert options.CaptureOptions(axis_map=" ", incoming_pattern="").validate() == options.CaptureOptions()


def test_decompose_validates_once_at_its_entry():
    """A bad option stops decompose() before it reads the capture (here: none at all)."""
    from ist_addon.decompose import Options, decompose
    assert Options is options.DecomposeOptions
    with pytest.raises(ISTError, match="^normal_iterations must be"):
        decompose(None, Options(normal_iterations=21))


def test_the_defaults_match_the_core_they_configure():
    from ist_addon import tree
    from ist_addon.acquire.axes import DEFAULT_MAP
    from ist_addon.acquire.plan import make_plan
    import inspect
    assert options.DEFAULT_AXIS_MAP == DEFAULT_MAP
    assert set(options.DecomposeOptions.spec("levels").values) == set(tree.LEVELS)
    sig = inspect.signature(make_plan).parameters
    p = options.PlanOptions()
    assert (sig["max_zenith_deg"].default, sig["seed"].default, sig["dense_fraction"].default,
            sig["lobe_deg"].default, sig["min_separation_deg"].default) == \
        (p.max_zenith, p.seed, p.dense_fraction, p.lobe, p.min_separation)


def test_the_table_imports_no_numpy():
    code = "import sys; import ist_addon.options; print(sorted(m for m in ('numpy', 'bpy') if m in sys.modules))"
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.stdout.strip() == "[]", proc.stderr


def test_tree_json_options_keep_their_names_and_order():
    """decompose() stores asdict() of the options in tree.json, less the RUN_ONLY ones
    (where the run computes: --scheduler, --workers): the keys of existing trees."""
    assert options.RUN_ONLY == ("scheduler", "workers")
    assert [k for k in asdict(options.DecomposeOptions()) if k not in options.RUN_ONLY] == [
        "terms", "levels", "color_on", "curves", "lam", "mu", "seed", "max_terms", "grid", "normals",
        "normal_iterations", "normal_tol", "tangent_axis", "n_columns", "n_rows", "conf_floor", "pbr"]


# ------------------------------------------------------------------ Blender

DRIVER = PRELUDE + r"""
src, work, out = sys.argv[-3:]
addon = register_from_checkout(src, work)
props = importlib.import_module(PKG + ".operators.props")
job = importlib.import_module(PKG + ".operators.job")


def dump(rna):
    d = {}
    for p in rna.properties:
        if p.identifier in ("rna_type", "name"):
            continue
        e = {"type": p.type, "name": p.name, "description": p.description, "subtype": p.subtype}
        if p.type in ("INT", "FLOAT"):
            e.update(default=p.default, min=p.hard_min, max=p.hard_max, soft_max=p.soft_max, unit=p.unit)
        elif p.type == "ENUM":
            e.update(default=p.default, items=[[i.identifier, i.name, i.description] for i in p.enum_items])
        else:
            e.update(default=p.default)
        d[p.identifier] = e
    return d


s = bpy.context.scene
R = {"ist_settings": dump(s.ist_settings.bl_rna), "ist_capture": dump(s.ist_capture.bl_rna),
     "machine": dump(props.machine().bl_rna),
     "import_capture": dump(bpy.ops.import_scene.ist_capture.get_rna_type()),
     "keys": {"decompose": list(props.DECOMPOSE_KEYS), "capture": list(props.CAPTURE_KEYS)}}
# the panel's settings as the import operator passes them on to the core
argv = lambda: job.decompose_argv("py", "/c", "/o.ist", **{k: getattr(s.ist_settings, k)
                                                            for k in props.DECOMPOSE_KEYS})
R["core_argv"] = argv()
for k, v in json.load(open(os.path.join(work, "set.json"))).items():
    setattr(s.ist_settings, k, v)
R["core_argv_set"] = argv()
addon.unregister()
json.dump(R, open(out, "w"))
"""


def _blender_value(s, v):
    return str(v) if s.kind in ("enum", "count_or_auto") else math.radians(v) if s.subtype == "ANGLE" else v


def _same(got, want):
    """Equal, floats to float32 precision (Blender stores them so)."""
    if isinstance(want, float):
        return got == pytest.approx(want, rel=1e-6)
    return got == want and type(got) is type(want)


@pytest.fixture(scope="module")
def blender(tmp_path_factory):
    root = tmp_path_factory.mktemp("options")
    (root / "work").mkdir()
    changed = samples(options.DecomposeOptions)[1]
    (root / "work" / "set.json").write_text(json.dumps(
        {s.prop: _blender_value(s, getattr(changed, s.name)) for s in changed.specs() if s.prop}))
    R = run_driver(root, DRIVER, ROOT, root / "work", out="out.json", tmpdir=root, timeout=240)
    R["_changed"] = changed
    return R


@pytest.mark.blender
@pytest.mark.parametrize("group", GROUPS)
def test_blender_properties_are_the_table_rows(blender, group):
    rna = blender[group]
    rows = [s for c in GROUPS[group] for s in TABLES[c].specs() if s.prop]
    # the generated properties, and nothing else that looks like an option
    assert set(rna) - NOT_OPTIONS[group] == {s.prop for s in rows}
    acts = {c: actions(c) for c in GROUPS[group]}
    for c in GROUPS[group]:
        for s in TABLES[c].specs():
            if not s.prop:
                continue
            p = rna[s.prop]
            assert (p["name"], p["description"]) == (s.label, s.help), s.name
            want = {"int": "INT", "float": "FLOAT", "bool": "BOOLEAN", "str": "STRING"}.get(s.kind, "ENUM")
            assert p["type"] == want, s.name
            assert _same(p["default"], _blender_value(s, s.default)), s.name
            if s.flag and not s.required:    # the panel's default is the command line's
                assert _same(p["default"], _blender_value(s, acts[c][s.name].default)), s.name
            if want == "ENUM":
                assert [tuple(i) for i in p["items"]] == list(s.enum_items()), s.name
                ids = [i[0] for i in p["items"]]
                if s.kind == "enum":
                    assert tuple(ids) == acts[c][s.name].choices, s.name
                else:           # count_or_auto: each item is a value the core takes, and only those
                    assert ids == ["auto"] + [str(k) for k in range(s.range[0], s.range[1] + 1)]
                    for i in ids + [str(s.range[0] - 1), str(s.range[1] + 1)]:
                        ok = i in ids
                        try:
                            TABLES[c].from_args(parse(c, [s.flag, i])).validate()
                        except ISTError:
                            ok = not ok
                        assert ok, (s.name, i)
            if want in ("INT", "FLOAT"):
                assert p["unit"] == (s.unit or ("ROTATION" if s.subtype == "ANGLE" else "NONE")), s.name
                if not s.unit:      # (Blender reports no subtype for a property with a unit)
                    assert p["subtype"] == (s.subtype or "NONE"), s.name
                lo, hi = s.range
                # unbounded: Blender's own limit of the type (INT_MIN, -FLT_MAX, ...)
                assert _same(p["min"], _blender_value(s, lo)) if lo is not None else p["min"] < -2e9, s.name
                assert _same(p["max"], _blender_value(s, hi)) if hi is not None else p["max"] > 2e9, s.name
                if s.soft_max is not None:
                    assert _same(p["soft_max"], _blender_value(s, s.soft_max)), s.name
                # the bounds Blender enforces are the ones validate() enforces
                for bound in (lo, hi):
                    if bound is not None:
                        s.check(bound)     # per field: rules tying options together (mu with lam) aside


@pytest.mark.blender
def test_blender_keys_and_the_panels_command_line_are_the_tables(blender):
    D = options.DecomposeOptions
    assert blender["keys"] == {"decompose": [s.name for s in D.specs() if s.prop],
                               "capture": [s.name for s in options.CaptureOptions.specs() if s.prop]}
    argv = blender["core_argv"]
    a = build_parser("decompose").parse_args(argv[argv.index("decompose"):])
    assert D.from_args(a).validate() == D()                  # the panel's defaults are the core's
    argv = blender["core_argv_set"]
    a = build_parser("decompose").parse_args(argv[argv.index("decompose"):])
    got, want = D.from_args(a).validate(), blender["_changed"].validate()
    for s in D.specs():
        if s.prop:                                         # Blender floats are float32
            assert _same(getattr(got, s.name), getattr(want, s.name)), s.name
        else:
            assert getattr(got, s.name) == s.default, s.name


def test_mu_zero_with_sparsity_is_refused_before_any_work():
    """Issue 13 item 13: lam > 0 with mu = 0 has no minimum (W collapses); lam = mu = 0 is ACLS."""
    from ist_addon.errors import ISTError
    from ist_addon.options import DecomposeOptions
    with pytest.raises(ISTError, match="mu = 0 with lam = 100"):
        DecomposeOptions(mu=0.0).validate()
    assert DecomposeOptions(mu=0.0, lam=0.0).validate().mu == 0.0


def test_help_with_a_percent_sign_formats():
    proc = subprocess.run([sys.executable, "-m", "ist_addon", "decompose", "--help"],
                          cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0 and "20%" in proc.stdout, proc.stderr[-500:]
