"""The built extension zip installs and enables in real Blender (bpy 5.0.1).

`make test` runs `make package` first, so the zip under dist/ is the one built from
this checkout with Blender's own extension builder.
"""

import glob
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

INSTALL_SCRIPT = r"""
import json, sys, os
import bpy
zip_path, out = sys.argv[-2], sys.argv[-1]
res = bpy.ops.extensions.package_install_files(
    filepath=zip_path, repo="user_default", enable_on_install=True)
site = os.path.join(bpy.utils.user_resource('EXTENSIONS'), ".local", "lib",
                    "python3.11", "site-packages")
enabled = "bl_ext.user_default.inverse_shade_trees" in bpy.context.preferences.addons
bundled = sorted(os.listdir(site)) if os.path.isdir(site) else []
bpy.ops.preferences.addon_disable(module="bl_ext.user_default.inverse_shade_trees")
disabled = "bl_ext.user_default.inverse_shade_trees" not in bpy.context.preferences.addons
json.dump({"result": sorted(res), "enabled": enabled, "disabled": disabled,
           "bundled": bundled}, open(out, "w"))
"""


def _linux_zip():
    zips = glob.glob(str(ROOT / "dist" / "*linux_x64.zip"))
    if not zips:
        pytest.fail("dist/*linux_x64.zip missing: run `make package` (make test does)")
    return zips[0]


def test_zip_leaves_out_development_files():
    names = zipfile.ZipFile(_linux_zip()).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert any(n.startswith("ist_addon/") for n in names)
    for bad in ("tests/", "bench/", "tools/", ".ci/", ".venv/", "Makefile", ".git/"):
        assert not any(n.startswith(bad) for n in names), bad
    assert any(n.startswith("wheels/scipy-") for n in names)


def test_extension_installs_and_enables_in_blender(tmp_path):
    out = tmp_path / "result.json"
    script = tmp_path / "install.py"
    script.write_text(INSTALL_SCRIPT)
    env = dict(os.environ, HOME=str(tmp_path / "home"))
    proc = subprocess.run([sys.executable, str(script), _linux_zip(), str(out)],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(out.read_text())
    assert got["result"] == ["FINISHED"]
    assert got["enabled"] and got["disabled"]
    for mod in ("scipy", "serial"):
        assert mod in got["bundled"], got["bundled"]
    assert any(n.lower().startswith("openexr") for n in got["bundled"]), got["bundled"]
