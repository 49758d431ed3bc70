"""Design rules that keep the core Blender-free."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_core_source_never_imports_bpy():
    offenders = [str(p.relative_to(ROOT)) for p in (ROOT / "ist_addon").rglob("*.py")
                 if "import bpy" in p.read_text() or "from bpy" in p.read_text()]
    assert offenders == []


def test_core_modules_import_without_bpy():
    code = ("import sys, pkgutil, importlib, ist_addon\n"
            "for m in pkgutil.walk_packages(ist_addon.__path__, 'ist_addon.'):\n"
            "    if not m.name.endswith('__main__'): importlib.import_module(m.name)\n"
            "assert 'bpy' not in sys.modules, 'bpy was imported'\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
