"""Where a command writes: checked before the work, and held for the run.

Every command that writes (decompose -o, relight -o, report -o, pbr, plan -o/--plot,
inspect --plot, synth -o, capture -o) checks its outputs with `check_output` before it
reads or computes anything, so that a missing or read-only folder, or an output that
must not be replaced, is one ISTError at once instead of a traceback after the run:

    check_output(path, kind="file")      a file written whole (atomic.write_file)
    check_output(path, kind="folder")    a folder replaced whole (atomic.replace_folder)
    check_output(path, kind="into")      a folder written into (created if missing)

The --force rule is the same everywhere: an existing output (a file, a non-empty
folder, or for kind="into" a file the command would overwrite) is replaced only with
force=True, and a folder only when `replaceable(path)` says it is of the right kind
(a tree replaces a tree). Writability is tested by creating (and removing) a hidden
file where the output goes, which also sees read-only mounts and ACLs.

`claim_output` adds an exclusive lock for the run: a lock file `.NAME.lock` beside
the output (fcntl.flock; msvcrt.locking on Windows), which the kernel releases when
the process ends, however it ends. A second run to the same output exits at once,
naming the first run's pid (written in the lock file):

    with claim_output(out, kind="folder", force=args.force, replaceable=is_tree,
                      what="a shade tree") as out:
        ...work, then save...

Standard library only.
"""

import contextlib
import os
import sys
import time
from pathlib import Path

from . import atomic
from .errors import ISTError, name, path_name
from .paths import reason

KINDS = ("file", "folder", "into")
_LOCK_OFFSET = 1 << 20          # msvcrt locks this byte, so the pid at 0 stays readable


# ---------------------------------------------------------------- checks

def check_output(path, *, kind="file", force=False, replaceable=None, what=None,
                 parents=False, targets=(), option="--out"):
    """Check that `path` can be written now and that --force allows replacing what is
    there; returns `path` as a Path. ISTError naming the path and the problem otherwise.

    kind: 'file', 'folder' or 'into' (see the module doc). replaceable(path) -> bool:
    whether an existing non-empty folder may be replaced with force (default: any
    folder); what: how the message names the right kind ("a shade tree"). parents:
    missing parent folders will be created (their nearest existing ancestor must be
    writable). targets: for kind='into', the names (relative to `path`) the command
    will write; an existing one needs force. option: the flag that named `path`.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    path = Path(path)
    if not str(path) or "\0" in str(path):
        raise ISTError(f"{option} {path_name(path)}: not a usable path")
    where = _existing_ancestor(path.parent, path) if parents else _parent(path)
    if kind == "into":
        st = _stat(path)
        if st is not None:
            if not os.path.isdir(path):
                raise ISTError(f"{path}: exists and is not a folder; choose another {option}")
            _probe(path, path)
            clash = [t for t in targets if os.path.lexists(path / t)]
            if clash and not force:
                raise ISTError(f"{path}: already holds {len(clash)} of the files to write "
                               f"(e.g. {path_name(clash[0])}); pass --force to replace them")
            return path
        _probe(where, path)
        return path
    _probe(where, path)
    if _stat(path) is None:
        return path
    if kind == "file":
        if os.path.isdir(path):
            raise ISTError(f"{path}: is a folder; {option} must name a file")
        if not force:
            raise ISTError(f"{path}: already exists; pass --force to replace it")
        return path
    if not os.path.isdir(path):
        raise ISTError(f"{path}: exists and is not a folder; refusing to replace it")
    if not _nonempty(path):
        return path
    if replaceable is not None and not replaceable(path):
        raise ISTError(f"{path}: exists and is not {what or 'an output of this command'}; "
                       "refusing to replace it")
    if not force:
        raise ISTError(f"{path}: already exists and is not empty; pass --force to replace it")
    return path


def _stat(path):
    try:
        return os.lstat(path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise ISTError(f"{path}: cannot be looked at ({reason(exc)})") from None


def _nonempty(folder):
    try:
        with os.scandir(folder) as it:
            return any(True for _ in it)
    except OSError as exc:
        raise ISTError(f"{folder}: cannot be read ({reason(exc)})") from None


def _parent(path):
    folder = path.parent
    st = _stat(folder)
    if st is None:
        raise ISTError(f"{path}: folder {folder} does not exist")
    if not os.path.isdir(folder):
        raise ISTError(f"{path}: {folder} is not a folder")
    return folder


def _existing_ancestor(folder, path):
    while _stat(folder) is None and folder != folder.parent:
        folder = folder.parent
    if not os.path.isdir(folder):
        raise ISTError(f"{path}: {folder} is not a folder")
    return folder


def _probe(folder, path):
    """Create and remove a hidden file in `folder` (named as atomic's temporaries, so
    atomic.recover removes it after a hard kill)."""
    probe = Path(folder) / atomic.temp_name(path.name or "out", "tmp")
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        raise ISTError(f"{path}: cannot write in {folder} ({reason(exc)})") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


# ---------------------------------------------------------------- the lock

def lock_path(path):
    """The lock file of an output: `.NAME.lock` beside it."""
    path = Path(path)
    return path.with_name(f".{path.name}.lock")


@contextlib.contextmanager
def lock_output(path, option="--out"):
    """Hold an exclusive lock on the output `path` for the block; ISTError at once when
    another process holds it (naming its pid). The parent folder must exist."""
    lock = lock_path(path)
    fd = _acquire(lock, path, option)
    try:
        yield Path(path)
    finally:
        with contextlib.suppress(OSError):     # unlink first, then release (see _acquire)
            os.unlink(lock)
        os.close(fd)


@contextlib.contextmanager
def claim_output(path, *, kind="folder", option="--out", **check):
    """Lock `path` (lock_output), repair a hard-killed replacement of it
    (atomic.recover), then check_output(path, kind, **check). Yields the Path."""
    path = Path(path)
    parents = check.get("parents", False)
    check_output(path, kind=kind, option=option, **check)   # before the lock: its folder
    if parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    with lock_output(path, option) as path:
        if kind == "folder":
            atomic.recover(path)
        yield check_output(path, kind=kind, option=option, **check)


def _acquire(lock, path, option):
    """Open the lock file and lock it. A released lock file is unlinked before it is
    unlocked, so a run that locked an unlinked file sees a different inode at the path
    and starts again: only one run at a time holds the file that is at the path."""
    for _ in range(100):
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | getattr(os, "O_BINARY", 0), 0o666)
        except OSError as exc:
            raise ISTError(f"{path}: cannot create the lock file {lock} ({reason(exc)})") from None
        try:
            if not _try_lock(fd, lock):
                raise ISTError(f"{path}: another run is writing it ({_holder(fd)}); wait for it "
                               f"to end or choose another {option}")
            st = os.fstat(fd)
            try:
                now = os.stat(lock)
            except FileNotFoundError:
                now = None
            if now is not None and (now.st_dev, now.st_ino) == (st.st_dev, st.st_ino):
                _write_holder(fd)
                return fd
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)
    raise ISTError(f"{path}: cannot take the lock {lock}")


def _try_lock(fd, lock):
    if os.name == "nt":
        import msvcrt
        os.lseek(fd, _LOCK_OFFSET, os.SEEK_SET)
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True
    import fcntl
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError as exc:              # a file system without locks: say so, do not hang
        raise ISTError(f"{lock}: cannot be locked ({reason(exc)})") from None
    return True


def _write_holder(fd):
    text = f"pid {os.getpid()}, started {time.strftime('%Y-%m-%d %H:%M:%S')}"
    if sys.argv[1:]:
        text += ": " + " ".join(sys.argv[1:])
    data = text[:300].encode("utf-8", "backslashreplace") + b"\n"
    os.ftruncate(fd, 0)
    os.lseek(fd, 0, os.SEEK_SET)
    os.write(fd, data)


def _holder(fd):
    """What the lock file says about the run holding it ('pid 123, started ...')."""
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 400).decode("utf-8", "replace").strip()
    except OSError:
        text = ""
    if not text:
        return "pid unknown"
    head, sep, argv = text.partition(": ")      # 'pid N, started T' + ': ' + its command line
    return f"{name(head, 80)}{sep}{name(argv, 120)}" if sep else name(text, 200)
