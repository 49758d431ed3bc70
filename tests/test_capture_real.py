"""Optional real-data check (tools/check_real.py); skipped when the shared data is absent."""

import importlib.util
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CANDIDATES = [Path("/work/shared/data"), REPO.parent / "shared" / "data"]
DATA = next((p for p in CANDIDATES if (p / "diligent-ball").is_dir()
             and (p / "flash-bath-tile" / "capture.json").is_file()), None)


@pytest.mark.skipif(DATA is None, reason="real data (../shared/data) not present")
def test_real_data_checks(capsys):
    spec = importlib.util.spec_from_file_location("check_real", REPO / "tools" / "check_real.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rc = mod.main(["--data", str(DATA)])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "saturated pixel-channels flagged" in out and "FAIL" not in out
