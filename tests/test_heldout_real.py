"""Optional real-data check of `heldout` (issue 15, section 2): the DiLiGenT ball, trained
on 80 of its 96 photographs, relit at the other 16 (--every 6), against the photographs
in their own units. Skipped when the shared data (../shared/data) is absent, and unless
IST_REAL_HELDOUT=1 (the run takes 1-6 minutes on the 2-core machine, too long for every
`make test`): `IST_REAL_HELDOUT=1 .venv/bin/python -m pytest tests/test_heldout_real.py`.
The data are read in place, never copied."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CANDIDATES = [Path("/work/shared/data"), REPO.parent / "shared" / "data"]
BALL = next((p / "diligent-ball" for p in CANDIDATES if (p / "diligent-ball" / "filenames.txt").is_file()),
            None)


@pytest.mark.skipif(BALL is None, reason="real data (../shared/data/diligent-ball) not present")
@pytest.mark.skipif(os.environ.get("IST_REAL_HELDOUT") != "1",
                    reason="slow real-data check: set IST_REAL_HELDOUT=1 to run it")
def test_ball_heldout(tmp_path):
    out = tmp_path / "ball.json"
    p = subprocess.run([sys.executable, "-m", "ist_addon", "heldout", str(BALL), "--every", "6",
                        "--lambert", "--json", str(out), "--progress", "none"],
                       cwd=REPO, text=True, capture_output=True, timeout=1800)
    assert p.returncode == 0, p.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert (doc["n_train"], doc["n_heldout"]) == (80, 16)
    tree, lam = doc["models"]["tree"], doc["models"]["lambert"]
    assert len(tree["images"]) == 16
    # Measured: tree 0.0895 (K=1 by --terms auto; 0.093 before the 1D factors were
    # refitted on the table, backfit.py; 0.106 before the bases pooled every texel's
    # samples, pooled.splat_stats), Lambert 0.118; the bounds leave room for BLAS and
    # thread-count differences, and fail if the tree falls behind Lambert.
    assert tree["relative"] < 0.10 and lam["relative"] < 0.13, (tree["relative"], lam["relative"])
    assert tree["relative"] < lam["relative"]
    assert 0 < tree["bright_share"] < 1
