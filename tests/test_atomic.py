"""The one atomic writer (ist_addon/atomic.py): files, folders, modes, interrupts.

An interrupt or a kill at any step of a replacement leaves OUT the old folder or the
new one, and the next run puts back a folder a kill took away and removes the
temporaries of processes that are gone (issue 13 item 8). Files and folders honour
the umask like a plain open() / mkdir() (issue 11 item 5).
"""

import os
import signal
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ist_addon import atomic
from ist_addon.errors import ISTError
from ist_addon.istfile import load_tree, save_tree
from test_tree_io import make_tree

ROOT = Path(__file__).resolve().parents[1]


def _hidden(folder):
    return sorted(n for n in os.listdir(folder) if n.startswith("."))


def _dead_pid():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


# ---------------------------------------------------------------- files

def test_write_file_bytes_text_and_writer(tmp_path):
    atomic.write_file(tmp_path / "a.bin", b"\x00\x01")
    atomic.write_file(tmp_path / "b.txt", "line\n", sync=True)
    atomic.write_json(tmp_path / "c.json", {"k": [1, 2]})
    seen = []

    def writer(tmp):
        seen.append(tmp)
        Path(tmp).write_bytes(b"exr?")
    atomic.write_file(tmp_path / "d.exr", writer)
    assert (tmp_path / "a.bin").read_bytes() == b"\x00\x01"
    assert (tmp_path / "b.txt").read_bytes() == b"line\n"
    assert (tmp_path / "c.json").read_text() == '{\n "k": [\n  1,\n  2\n ]\n}\n'
    assert (tmp_path / "d.exr").read_bytes() == b"exr?"
    # the writer's temporary sits in the same folder, hidden, with the same extension
    tmp = Path(seen[0])
    assert tmp.parent == tmp_path and tmp.name.startswith(".d.exr.") and tmp.suffix == ".exr"
    assert _hidden(tmp_path) == []


def test_failed_write_keeps_the_old_file_and_no_temporary(tmp_path):
    f = tmp_path / "x.png"
    f.write_bytes(b"old")

    def boom(tmp):
        Path(tmp).write_bytes(b"half")
        raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        atomic.write_file(f, boom)
    assert f.read_bytes() == b"old" and os.listdir(tmp_path) == ["x.png"]
    with pytest.raises(ISTError, match="does not exist"):
        atomic.write_file(tmp_path / "missing" / "y.json", b"{}")


# ---------------------------------------------------------------- folders

def _fill(text):
    return lambda tmp: (tmp / "f.txt").write_text(text)


def test_replace_folder_rules(tmp_path):
    out = tmp_path / "out"
    atomic.replace_folder(out, _fill("one"))
    assert (out / "f.txt").read_text() == "one"
    with pytest.raises(ISTError, match="not empty.*--force"):
        atomic.replace_folder(out, _fill("two"))
    assert (out / "f.txt").read_text() == "one"
    atomic.replace_folder(out, _fill("two"), force=True)
    assert (out / "f.txt").read_text() == "two"
    (tmp_path / "empty").mkdir()
    atomic.replace_folder(tmp_path / "empty", _fill("e"))          # an empty folder is fine
    (tmp_path / "file").write_text("x")
    with pytest.raises(ISTError, match="not a folder"):
        atomic.replace_folder(tmp_path / "file", _fill("x"), force=True)
    with pytest.raises(ISTError, match="does not exist"):
        atomic.replace_folder(tmp_path / "no" / "out", _fill("x"))

    def boom(tmp):
        (tmp / "half").write_text("x")
        raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        atomic.replace_folder(out, boom, force=True)
    assert (out / "f.txt").read_text() == "two"
    assert _hidden(tmp_path) == []


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two-renames"])
def test_sigint_during_the_swap_is_delivered_after_it(tmp_path, monkeypatch, exchange):
    """A SIGINT landing between the two renames of the portable path (today: nothing at
    OUT) is held until the new folder is in place and the old one is gone."""
    # Python's own Ctrl-C handler, whatever the runner inherited: a shell that starts a
    # job in the background hands it SIGINT ignored, and Python then keeps it ignored
    saved = signal.signal(signal.SIGINT, signal.default_int_handler)
    if not exchange:
        monkeypatch.setattr(atomic, "_rename2", lambda a, b, how: False)
    out = tmp_path / "t.ist"
    save_tree(make_tree(np.random.default_rng(0), K=2), out)
    if exchange:
        real = atomic._rename2

        def rename2(a, b, how):
            done = real(a, b, how)
            signal.raise_signal(signal.SIGINT)     # swapped: interrupt before the cleanup
            return done
        monkeypatch.setattr(atomic, "_rename2", rename2)
    else:
        monkeypatch.setattr(atomic, "_rename2", lambda a, b, how: False)
        real = os.rename

        def rename(a, b):
            real(a, b)
            if Path(a) == out:
                signal.raise_signal(signal.SIGINT)  # old tree set aside: interrupt now
        monkeypatch.setattr(os, "rename", rename)
    try:
        with pytest.raises(KeyboardInterrupt):
            save_tree(make_tree(np.random.default_rng(1), K=3), out)
    finally:
        signal.signal(signal.SIGINT, saved)
    monkeypatch.undo()
    assert load_tree(out).n_terms == 3
    assert os.listdir(tmp_path) == ["t.ist"]


def test_recover_restores_a_lost_folder_and_removes_stale_temporaries(tmp_path):
    dead, me = _dead_pid(), os.getpid()
    out = tmp_path / "t.ist"
    for name, kind in ((f".t.ist.{dead}-0123abcd", "old"), (f".t.ist.{dead}-4567abcd", "tmp"),
                       (f".t.ist.{dead}-89abcdef", "del"), (f".t.ist.{me}-00000000", "tmp"),
                       (f".other.{dead}-0123abcd", "tmp"), (".t.ist.abc123", "tmp")):
        (tmp_path / f"{name}.{kind}").mkdir()
        (tmp_path / f"{name}.{kind}" / "what").write_text(kind)
    atomic.recover(out)
    # the complete old folder comes back; this process's own and other names are kept
    assert (out / "what").read_text() == "old"
    assert _hidden(tmp_path) == sorted([f".t.ist.{me}-00000000.tmp", f".other.{dead}-0123abcd.tmp",
                                        ".t.ist.abc123.tmp"])
    (tmp_path / f".t.ist.{dead}-0123abcd.old").mkdir()
    atomic.recover(out)                      # OUT is there: a stale .old is only removed
    assert (out / "what").read_text() == "old"
    assert f".t.ist.{dead}-0123abcd.old" not in _hidden(tmp_path)


# ---------------------------------------------------------------- a kill at each step

KILLER = textwrap.dedent("""
    import os, shutil, signal, sys
    from ist_addon import atomic
    from ist_addon.istfile import load_tree, save_tree
    src, out, mode, exchange = sys.argv[1:5]
    tree = load_tree(src)
    if exchange == "no":
        atomic._rename2 = lambda a, b, how: False
    die = lambda: os.kill(os.getpid(), signal.SIGKILL)
    n = {"rename": 0}
    real_rename, real_replace, real_rmtree = os.rename, os.replace, shutil.rmtree
    real2 = atomic._rename2
    def rename(a, b):
        real_rename(a, b)
        n["rename"] += 1
        if mode == f"after-rename-{n['rename']}":
            die()
    def replace(a, b):
        if mode == "in-build":
            die()
        real_replace(a, b)
    def rename2(a, b, how):
        done = real2(a, b, how)
        if mode == "after-exchange" and how == "exchange":
            die()
        return done
    def rmtree(p, *a, **k):
        if mode == "in-rmtree":
            os.unlink(next(x for x in __import__("pathlib").Path(p).rglob("*.exr")))
            die()
        real_rmtree(p, *a, **k)
    os.rename, os.replace, shutil.rmtree, atomic._rename2 = rename, replace, rmtree, rename2
    save_tree(tree, out)
    print("finished")
""")

STEPS = [("no", "in-build", 2), ("no", "after-rename-1", None), ("no", "after-rename-2", 3),
         ("no", "after-rename-3", 3), ("no", "in-rmtree", 3),
         ("yes", "in-build", 2), ("yes", "after-exchange", 3), ("yes", "in-rmtree", 3)]


@pytest.mark.skipif(os.name != "posix", reason="SIGKILL")
@pytest.mark.parametrize("exchange, mode, at_out", STEPS,
                         ids=[f"{'renameat2' if e == 'yes' else 'two-renames'}-{m}" for e, m, _ in STEPS])
def test_a_kill_at_each_step_leaves_old_or_new_and_the_next_run_cleans_up(
        tmp_path, exchange, mode, at_out):
    if exchange == "yes" and atomic._RENAME2 is None:
        pytest.skip("no renameat2 / renamex_np here")
    work = tmp_path / "w"
    work.mkdir()
    src, out = tmp_path / "new.ist", work / "t.ist"
    save_tree(make_tree(np.random.default_rng(1), K=3), src)
    save_tree(make_tree(np.random.default_rng(0), K=2), out)
    p = subprocess.run([sys.executable, "-c", KILLER, src, out, mode, exchange], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == -signal.SIGKILL, p.stdout + p.stderr
    assert _hidden(work), "the kill should leave a temporary behind"
    if at_out is None:
        assert not out.exists()          # killed between the two renames of the portable path
    else:
        assert load_tree(out).n_terms == at_out
    # the next run: OUT is the old tree again (or the new one) and nothing stale is left
    atomic.recover(out)
    assert load_tree(out).n_terms == (2 if at_out is None else at_out)
    assert os.listdir(work) == ["t.ist"]
    save_tree(make_tree(np.random.default_rng(2), K=1), out)
    assert load_tree(out).n_terms == 1 and os.listdir(work) == ["t.ist"]


def test_the_save_imports_nothing(tmp_path):
    """Everything the save needs is imported with istfile, before a command installs
    its signal handlers: a SIGTERM inside OpenEXR's first import gave 'ImportError:
    initialization failed' (issue 13 item 10)."""
    src = save_tree(make_tree(np.random.default_rng(0)), tmp_path / "a.ist")
    code = textwrap.dedent(f"""
        import sys
        from ist_addon.istfile import load_tree, save_tree
        tree = load_tree({str(src)!r})
        before = set(sys.modules)
        save_tree(tree, {str(tmp_path / 'b.ist')!r})
        print(sorted(set(sys.modules) - before))
    """)
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[]"


# ---------------------------------------------------------------- modes under a umask

def _modes(paths):
    bad = []
    for top in paths:
        for p in [top, *Path(top).rglob("*")] if Path(top).is_dir() else [top]:
            m = stat.S_IMODE(os.lstat(p).st_mode)
            want = 0o755 if Path(p).is_dir() else 0o644
            if m != want:
                bad.append(f"{oct(m)} {p}")
    return bad


def test_every_output_honours_the_umask(tmp_path):
    """Under umask 022 every file the commands write is 0644 and every folder 0755
    (today: EXR, PNG, capture.json, plan.json 0600; .ist and report folders 0700)."""
    t = tmp_path
    steps = [
        ["synth", "--preset", "demo", "--size", "16", "--images", "30", "--out", t / "cap", "--quiet"],
        ["synth", "--preset", "tiny", "--size", "8", "--images", "3", "--format", "png8",
         "--sample-mask", "disk", "--out", t / "png", "--quiet"],
        ["decompose", t / "cap", "-o", t / "t.ist", "--terms", "1", "--levels", "tabular", "--no-pbr"],
        ["decompose", t / "cap", "-o", t / "t.ist", "--terms", "2", "--force"],   # replaced
        ["report", t / "t.ist", "--no-compare"],
        ["report", t / "t.ist", "-o", t / "rep", "--no-compare"],
        ["inspect", t / "cap", "--no-pixels", "--plot", t / "dirs.png"],
        ["plan", "--views", "2", "--lights", "4", "--out", t / "plan.json", "--plot", t / "cov.png"],
        ["relight", t / "t.ist", "--capture", t / "cap", "--out", t / "rel"],
    ]
    script = "import os, subprocess, sys\nos.umask(0o022)\n" + "".join(
        f"r = subprocess.run([sys.executable, '-m', 'ist_addon', *{[str(a) for a in s]!r}])\n"
        f"assert r.returncode == 0, {s[0]!r}\n" for s in steps)
    p = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    outs = [t / n for n in ("cap", "png", "t.ist", "rep", "dirs.png", "plan.json", "cov.png", "rel")]
    assert (t / "t.ist" / "report" / "index.html").is_file() and (t / "png" / "mask.png").is_file()
    assert _modes(outs) == []
    assert [n for n in os.listdir(t) if n.startswith(".")] == []
