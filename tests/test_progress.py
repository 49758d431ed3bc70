"""One progress model (ist_addon/progress.py): nested stages, a rising fraction with an
ETA, the heartbeat, the JSON lines and the cancel handler both commands share; and the
fraction of a real `decompose --normals on` run against time."""

import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ist_addon.progress import JsonLines, Progress, as_progress, cancel_on_signals
from ist_addon.synth import make_capture

ROOT = Path(__file__).resolve().parents[1]


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _root(clock=None):
    recs = []
    return Progress(recs.append, clock=clock or Clock()), recs


# ---------------------------------------------------------------- the model

def test_stages_map_onto_their_weights_and_sub_runs_onto_their_parents_share():
    p, recs = _root()
    p.plan([("a", 1), ("b", 3)])
    p("a", 0.5)
    assert recs[-1]["fraction"] == 0.125 and recs[-1]["stage"] == "a"
    sub = p.sub("b").plan([("x", 1), ("y", 1)])
    sub("x", 1.0, "half of b")
    assert recs[-1]["fraction"] == 0.625 and recs[-1]["stage"] == "x"
    sub.sub("y", 0.5, 1.0)("anything", 0.0)       # a run without a plan is one stage
    assert recs[-1]["fraction"] == 0.8125
    sub("y", 1.0)
    assert recs[-1]["fraction"] == 1.0 and recs[-1]["stage_fraction"] == 1.0


def test_the_fraction_only_rises_and_an_undeclared_stage_does_not_move_it():
    p, recs = _root()
    p.plan([("a", 1), ("b", 1)])
    p("b", 0.5)
    p("a", 0.2, "an earlier stage again")
    p("nowhere", 1.0)
    assert [r["fraction"] for r in recs] == [0.75, 0.75, 0.75]
    assert recs[1]["message"] == "an earlier stage again"


def test_every_record_has_an_eta_from_the_pace_so_far():
    clock = Clock()
    p, recs = _root(clock)
    p.plan([("a", 1)])
    p("a", 0.0)
    clock.t += 10.0
    p("a", 0.25, objective=1.5)
    assert recs[0]["eta"] is None                  # no progress yet: no estimate
    r = recs[1]
    assert r["eta"] == 30.0 and r["elapsed"] == 10.0 and r["objective"] == 1.5
    assert set(r) == {"stage", "fraction", "stage_fraction", "message", "objective", "elapsed", "eta"}


def test_a_labelled_sub_run_reports_as_one_stage_with_its_prefix():
    p, recs = _root()
    p.plan([("first", 1), ("alternation", 1)])
    alt = p.sub("alternation", label="normals").plan([("iteration 1", 1), ("iteration 2", 1)])
    step = alt.sub("iteration 2", prefix="iteration 2: ").plan([("matrix", 1), ("brdf", 1)])
    step("brdf", 0.5, "basis 1/2")
    r = recs[-1]
    assert r["stage"] == "normals" and r["message"] == "iteration 2: basis 1/2"
    assert r["fraction"] == 0.9375 and r["stage_fraction"] == 0.875   # of the alternation


def test_old_style_callbacks_still_work():
    seen = []
    p = as_progress(lambda stage, fraction, message="", objective=None:
                    seen.append((stage, fraction, message, objective)))
    p.plan([("matrix", 1), ("weights", 1)])
    p("weights", 1.0, "SACLS", 2.5)
    assert seen == [("weights", 1.0, "SACLS", 2.5)]
    assert as_progress(p) is p
    as_progress(None)("stage", 0.5)                # silent


def test_the_heartbeat_creeps_towards_the_end_of_the_stage_and_never_reaches_it():
    clock = Clock()
    p, recs = _root(clock)
    p.plan([("a", 1), ("b", 1)])
    clock.t += 5.0
    p("a", 0.5)                                    # 0.25 in 5 s: 20 s per unit
    assert not p.beat()                            # no time has passed
    seen = []
    for _ in range(50):
        clock.t += 1.0
        assert p.beat()
        seen.append(recs[-1]["fraction"])
    assert seen == sorted(seen) and len(set(seen)) == len(seen)
    assert 0.25 < seen[0] < 0.3 and seen[-1] < 0.5                    # towards a's end, 0.5
    assert recs[-1]["stage"] == "a" and recs[-1]["eta"] > 0
    p("a", 0.6)                                    # behind the estimate: the fraction holds
    assert recs[-1]["fraction"] == seen[-1]
    p("a", 1.0)                                    # a is done: the target is b's end
    clock.t += 1.0
    assert p.beat() and 0.5 < recs[-1]["fraction"] < 1.0


def test_the_heartbeat_thread_writes_between_reports_and_stops():
    recs = []
    p = Progress(recs.append).plan([("a", 1)])
    time.sleep(0.05)
    p("a", 0.01)                                   # about 5 s per unit
    p.start_heartbeat(0.01)
    for _ in range(200):
        if len(recs) >= 3:
            break
        time.sleep(0.01)
    p.stop_heartbeat()
    n = len(recs)
    assert n >= 3 and all(a["fraction"] < b["fraction"] for a, b in zip(recs[1:], recs[2:]))
    time.sleep(0.05)
    assert len(recs) == n


def test_plan_refuses_bad_weights():
    with pytest.raises(ValueError):
        Progress().plan([("a", -1)])


# ---------------------------------------------------------------- the shared writer and handler

def test_json_lines_are_whole_flushed_lines():
    buf = io.StringIO()
    JsonLines(buf)({"stage": "x", "fraction": 0.5})
    assert buf.getvalue() == '{"stage": "x", "fraction": 0.5}\n'


def test_sigint_and_sigterm_cancel_then_a_second_sigterm_is_ignored_and_handlers_come_back():
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for sig in (signal.SIGTERM, signal.SIGINT):
        with pytest.raises(KeyboardInterrupt):
            with cancel_on_signals():
                os.kill(os.getpid(), sig)
                time.sleep(5)                      # the handler raises here
        assert {s: signal.getsignal(s) for s in before} == before
    with pytest.raises(KeyboardInterrupt):
        with cancel_on_signals():
            try:
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(5)
            except KeyboardInterrupt:
                assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN
                os.kill(os.getpid(), signal.SIGTERM)     # ignored: the clean-up goes on
                time.sleep(0.05)
                raise
    assert {s: signal.getsignal(s) for s in before} == before


def test_outside_the_main_thread_nothing_is_installed():
    out = []

    def body():
        with cancel_on_signals():
            out.append(signal.getsignal(signal.SIGTERM))
    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert out == [signal.getsignal(signal.SIGTERM)]


# ---------------------------------------------------------------- a real run

def fraction_gaps(recs):
    """(run seconds, longest time the overall fraction did not rise)."""
    recs = [r for r in recs if r.get("fraction") is not None]
    last_t, last_f, worst = 0.0, -1.0, 0.0
    for r in recs:
        if r["fraction"] > last_f:
            worst = max(worst, r["elapsed"] - last_t)
            last_t, last_f = r["elapsed"], r["fraction"]
    return recs[-1]["elapsed"], max(worst, recs[-1]["elapsed"] - last_t)


def test_decompose_with_normals_rises_steadily_with_an_eta(tmp_path):
    """With --normals on the fraction sat at 0 through the Ward fit and at 0.95 through
    the whole Section 5 alternation; now no gap exceeds 5% of the run."""
    cap = make_capture(tmp_path / "cap", preset="demo", size=16, n_images=40, normals=True)
    proc = subprocess.run([sys.executable, "-m", "ist_addon", "decompose", str(cap), "-o",
                           str(tmp_path / "t.ist"), "--normals", "on", "--normal-iterations", "3",
                           "--progress", "json"],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    recs = [json.loads(line) for line in proc.stderr.splitlines() if line.startswith("{")]
    fr = [r["fraction"] for r in recs]
    assert fr == sorted(fr) and fr[-1] == 1.0
    assert all("eta" in r for r in recs)
    assert all(isinstance(r["eta"], (int, float)) for r in recs if r["fraction"] >= 0.01)
    assert recs[-1]["eta"] == 0.0
    stages = {r["stage"] for r in recs}
    assert {"normals", "matrix", "weights", "basis", "brdf", "errors"} <= stages
    run, gap = fraction_gaps(recs)
    assert gap <= 0.05 * run, f"the fraction stood still for {gap:.2f} s of a {run:.2f} s run"
    # the Ward fit and the alternation both move the fraction (they weighed 0 before)
    ward = [r["fraction"] for r in recs if r["stage"] == "normals" and r["elapsed"] < 0.5 * run]
    alt = [r["fraction"] for r in recs if r["message"].startswith("iteration")]
    assert ward and max(ward) > 0 and alt and max(alt) - min(alt) > 0.2


def test_bar_fits_the_terminal_and_shows_the_eta():
    """Issue 17 item 10: every bar line fits 80 (and 60) columns, so it never wraps."""
    from ist_addon.progress import bar_line
    rec = {"stage": "normals", "fraction": 0.4213, "stage_fraction": 0.5, "objective": None,
           "message": "iteration 2: refine 512/1024 texels of a long message " * 3,
           "elapsed": 1234.5, "eta": 1695.0}
    for width in (80, 60, 200):
        line = bar_line(rec, width)
        assert len(line) == width - 1 and "42.1%" in line and "eta 1695s" in line
    assert "eta" not in bar_line({**rec, "eta": None}, 80)


def _bar_segments(out: bytes):
    """The bar lines a terminal received (each redraw starts with a carriage return)."""
    return [seg for line in out.decode().replace("\r\n", "\n").split("\n")
            for seg in line.split("\r") if seg.startswith("[")]


def test_decompose_bar_on_a_real_terminal(tmp_path):
    """A real pty of 80 columns, narrowed to 60 while decompose runs (one run for both
    widths): every line of the bar is exactly as wide as the terminal it was written to,
    less one, so it never wraps, and the bar follows the resize."""
    import fcntl
    import pty
    import struct
    import termios
    cap = tmp_path / "cap"
    subprocess.run([sys.executable, "-m", "ist_addon", "synth", "--preset", "demo", "--size", "8",
                    "--images", "20", "--out", str(cap), "--quiet"], cwd=ROOT, check=True)
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    proc = subprocess.Popen([sys.executable, "-m", "ist_addon", "decompose", str(cap), "-o",
                             str(tmp_path / "t.ist"), "--terms", "2", "--progress", "bar"],
                            cwd=ROOT, stdin=slave, stdout=subprocess.DEVNULL, stderr=slave,
                            env={k: v for k, v in os.environ.items() if k != "COLUMNS"})
    os.close(slave)
    out, narrowed = b"", False
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:          # EIO: the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
        wide = _bar_segments(out)
        if not narrowed and len(wide) >= 3 and any("eta" in seg for seg in wide):
            fcntl.ioctl(master, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 60, 0, 0))
            narrowed = True
    assert proc.wait(timeout=300) == 0
    os.close(master)
    lines = _bar_segments(out)
    widths = [len(seg) for seg in lines]
    assert narrowed and 79 in widths and 59 in widths, widths
    cut = widths.index(59)                  # 79 up to the resize, 59 from the first line after
    assert cut >= 3 and set(widths[:cut]) == {79} and set(widths[cut:]) == {59}, widths
    assert any("eta" in seg for seg in lines[:cut]) and any("eta" in seg for seg in lines[cut:])
    assert len(widths) - cut >= 3
