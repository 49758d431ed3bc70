"""Camera triggers and the pickup of the new image from the incoming folder.

--trigger-cmd forms:
  gcode:M62 P0;G4 P0.2;M63 P0   blocks sent to the gantry controller, ';'-separated:
                                 an output pin (M62/M63, M64/M65 on grblHAL; M8/M9
                                 coolant on stock GRBL) wired to the camera's remote
                                 port, held by a dwell G4 (whose `ok` comes after it)
  shell:gphoto2 --trigger-capture   or any text without a prefix: a shell command
                                 (a tethering tool), run with a timeout; it gets the
                                 environment variables IST_SHOT (plan index) and
                                 IST_SHOT_NAME (e.g. shot_0007)

Either way the camera (or the tool) puts a file in the incoming folder. The pickup
waits for a file that was not there before the trigger and whose size and mtime stay
the same for `stable_s` seconds, then moves it into the capture's images/ as
shot_NNNN<ext> (no-clobber: an existing target is never overwritten).
"""

import errno
import fnmatch
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

from .errors import AcquireError, TriggerError

IGNORED_SUFFIXES = (".part", ".tmp", ".crdownload", ".partial")


def shot_name(index):
    return f"shot_{index:04d}"


class GcodeTrigger:
    """Fires the camera through the gantry controller (an output pin M-code)."""

    def __init__(self, gantry, blocks, timeout=10.0):
        self.gantry, self.blocks, self.timeout = gantry, blocks, timeout

    def fire(self, index):
        for block in self.blocks:
            self.gantry.command(block, timeout=self.timeout)

    def __str__(self):
        return "gcode:" + ";".join(self.blocks)


class ShellTrigger:
    """Fires the camera with an external command (a tethering tool), with a timeout."""

    def __init__(self, command, timeout=30.0):
        self.command, self.timeout = command, timeout

    def fire(self, index):
        env = dict(os.environ, IST_SHOT=str(index), IST_SHOT_NAME=shot_name(index))
        proc = subprocess.Popen(self.command, shell=True, env=env, start_new_session=True,
                                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)
        try:
            _, err = proc.communicate(timeout=self.timeout)
        except subprocess.TimeoutExpired:
            _kill_group(proc)
            raise TriggerError(f"trigger command {self.command!r} did not finish within "
                               f"{self.timeout:g} s and was killed") from None
        except BaseException:           # Ctrl-C / Cancel: the tool must not outlive the run
            _kill_group(proc)
            raise
        if proc.returncode != 0:
            tail = err.decode("utf-8", "replace").strip().splitlines()[-3:]
            raise TriggerError(f"trigger command {self.command!r} failed with exit code "
                               f"{proc.returncode}" + (f": {' / '.join(tail)}" if tail else ""))

    def __str__(self):
        return "shell:" + self.command


def _kill_group(proc):
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    proc.communicate()


def parse_trigger(text, gantry, timeout):
    text = (text or "").strip()
    if text.startswith("gcode:"):
        blocks = [b.strip() for b in text[len("gcode:"):].split(";") if b.strip()]
        if not blocks:
            raise AcquireError("--trigger-cmd gcode: names no G-code block (e.g. 'gcode:M8;G4 P0.2;M9')")
        for b in blocks:
            if not b.isascii() or "\n" in b:
                raise AcquireError(f"--trigger-cmd: G-code block {b!r} is not a single ASCII line")
        return GcodeTrigger(gantry, blocks, timeout)
    if text.startswith("shell:"):
        text = text[len("shell:"):].strip()
    if not text:
        raise AcquireError("--trigger-cmd is empty; give 'gcode:BLOCKS' or a shell command")
    return ShellTrigger(text, timeout)


class Incoming:
    """The folder the camera or the tethering tool drops new images into."""

    def __init__(self, folder, pattern="*", stable_s=0.5, poll=0.05):
        self.folder, self.pattern = Path(folder), pattern
        self.stable_s, self.poll = stable_s, poll
        if not self.folder.is_dir():
            raise AcquireError(f"{self.folder}: the incoming folder does not exist")

    def _scan(self):
        out = {}
        try:
            entries = list(os.scandir(self.folder))
        except OSError as exc:
            raise TriggerError(f"{self.folder}: cannot list the incoming folder ({exc})") from None
        for e in entries:
            if (e.name.startswith(".") or e.name.lower().endswith(IGNORED_SUFFIXES)
                    or not fnmatch.fnmatch(e.name, self.pattern)):
                continue
            try:
                st = e.stat()
            except FileNotFoundError:
                continue
            if not e.is_file():
                continue
            out[e.name] = (st.st_ino, st.st_size, st.st_mtime_ns)
        return out

    def snapshot(self):
        return self._scan()

    def wait_new(self, before, timeout):
        """The one new, complete file after a trigger (size and mtime stable)."""
        deadline = time.monotonic() + timeout
        seen = {}      # name -> (key, first time the key was seen)
        while True:
            now = time.monotonic()
            cur = self._scan()
            new = {n: k for n, k in cur.items() if before.get(n) != k}
            stable = []
            for n, k in new.items():
                if n not in seen or seen[n][0] != k:
                    seen[n] = (k, now)
                elif k[1] > 0 and now - seen[n][1] >= self.stable_s:
                    stable.append(n)
            if stable:
                if len(new) > 1:
                    raise TriggerError(
                        f"{self.folder}: {len(new)} new files after one trigger "
                        f"({', '.join(sorted(new))}); set --incoming-pattern to pick one kind")
                return self.folder / stable[0]
            if now > deadline:
                what = (f"a new file ({', '.join(sorted(new))}) never became stable" if new
                        else "no new image arrived")
                raise TriggerError(f"{self.folder}: {what} within {timeout:g} s of the trigger")
            time.sleep(self.poll)


def move_no_clobber(src, dest):
    """Move src to dest atomically without ever overwriting dest.

    Same filesystem: a hard link then unlink of src (dest appears whole, at once).
    Across filesystems: copy to a hidden .part beside dest, fsync, link into place.
    """
    src, dest = Path(src), Path(dest)
    try:
        os.link(src, dest)
    except FileExistsError:
        raise TriggerError(f"{dest}: already exists; refusing to overwrite it with {src}") from None
    except OSError as exc:
        if exc.errno == errno.EXDEV:
            _copy_then_link(src, dest)
        elif exc.errno in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EMLINK):
            if dest.exists():
                raise TriggerError(f"{dest}: already exists; refusing to overwrite it") from None
            os.rename(src, dest)
            return dest
        else:
            raise TriggerError(f"cannot move {src} to {dest}: {exc}") from None
    else:
        pass
    try:
        os.unlink(src)
    except FileNotFoundError:
        pass
    return dest


def _copy_then_link(src, dest):
    tmp = dest.with_name("." + dest.name + ".part")
    with open(src, "rb") as fi, open(tmp, "wb") as fo:
        shutil.copyfileobj(fi, fo)
        fo.flush()
        os.fsync(fo.fileno())
    try:
        os.link(tmp, dest)
    except FileExistsError:
        raise TriggerError(f"{dest}: already exists; refusing to overwrite it with {src}") from None
    finally:
        os.unlink(tmp)
