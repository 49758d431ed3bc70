"""A GRBL 1.1 client over a serial port (pyserial), for the gantry of a capture rig.

Line protocol: one block at a time, answered by `ok`, `error:N` or `ALARM:N`
(send-response, no character-counting streaming: a capture moves rarely and waits
for Idle after every move anyway). Realtime bytes, never followed by a newline:
`?` status report, `!` feed hold, `~` cycle start, 0x18 soft reset (answered by the
banner `Grbl 1.1h ['$' for help]`). Status reports look like
`<Idle|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>`.

Every wait has a timeout; a timeout, an error reply, an alarm and a lost port each
raise their own GantryError subclass with GRBL's meaning of the code.
"""

import re
import time
from collections import deque
from dataclasses import dataclass

from .axes import gcode_move
from .errors import GantryAlarm, GantryDisconnected, GantryError, GantryTimeout

try:    # pyserial's flush() calls tcdrain, which raises termios.error on a dead tty
    from termios import error as _TermiosError
except ImportError:     # Windows
    class _TermiosError(Exception):
        pass

SOFT_RESET, STATUS, FEED_HOLD, CYCLE_START = b"\x18", b"?", b"!", b"~"
BANNER = re.compile(r"^Grbl\s+(\S+)\s*\[.*\]")

# GRBL 1.1 error codes (doc/csv/error_codes_en_US.csv), the ones a capture can meet.
ERRORS = {
    1: "G-code words consist of a letter and a value; letter was not found",
    2: "numeric value format is not valid or missing an expected value",
    3: "'$' system command was not recognized or supported",
    4: "negative value received for an expected positive value",
    5: "homing cycle is not enabled via settings ($22)",
    8: "'$' command cannot be used unless Grbl is IDLE",
    9: "G-code locked out during alarm or jog state (home with $H or unlock with $X)",
    11: "max characters per line exceeded; line was not processed",
    15: "jog target exceeds machine travel",
    20: "unsupported or invalid g-code command found in block",
    21: "more than one g-code command from the same modal group in block",
    22: "feed rate has not yet been set or is undefined",
    23: "g-code command in block requires an integer value",
    24: "two g-code commands that both require XYZ axis words in block",
    25: "a g-code word was repeated in the block",
    26: "a g-code command requires XYZ axis words but none were found",
    28: "a g-code command is missing a required P or L value word",
    33: "the motion command has an invalid target",
    36: "unused, leftover g-code words in the block",
}
ALARMS = {
    1: "hard limit triggered; machine position is likely lost, re-home",
    2: "soft limit: motion target exceeds machine travel; position retained",
    3: "reset while in motion; position lost, re-home",
    4: "probe fail: probe not in the expected initial state",
    5: "probe fail: probe did not contact within the programmed travel",
    6: "homing fail: reset during active homing cycle",
    7: "homing fail: safety door was opened during homing",
    8: "homing fail: cycle failed to clear limit switch when pulling off",
    9: "homing fail: could not find limit switch within search distance",
    10: "homing fail: second limit switch of a dual axis not found",
}


def error_text(code):
    return ERRORS.get(code, "unknown error code (see GRBL's error_codes_en_US.csv)")


def alarm_text(code):
    return ALARMS.get(code, "unknown alarm code")


class GrblCommandError(GantryError):
    def __init__(self, line, code):
        self.line, self.code = line, code
        super().__init__(f"GRBL answered error:{code} to {line!r} ({error_text(code)})")


@dataclass
class Status:
    state: str              # 'Idle', 'Run', 'Hold:0', 'Alarm', 'Home', ...
    mpos: tuple = None
    wpos: tuple = None
    wco: tuple = None
    raw: str = ""

    @property
    def base(self):
        return self.state.split(":")[0]


def parse_status(line):
    """Parse a GRBL 1.1 status report `<State|MPos:..|FS:..|WCO:..>`."""
    body = line.strip()[1:-1]
    fields = body.split("|")
    st = Status(fields[0], raw=line.strip())
    for f in fields[1:]:
        key, _, val = f.partition(":")
        if key in ("MPos", "WPos", "WCO"):
            try:
                vec = tuple(float(x) for x in val.split(","))
            except ValueError:
                continue
            setattr(st, key.lower(), vec)
    return st


class GrblClient:
    """Talks to one GRBL controller. `axes` is the axis order of its status reports."""

    def __init__(self, port, reply_timeout=10.0, poll_interval=0.1, axes="XYZABC",
                 position_tolerance=0.01):
        self.port = port
        self.reply_timeout = reply_timeout
        self.poll_interval = poll_interval
        self.axes = axes
        self.tolerance = position_tolerance
        self.version = None
        self.wco = None
        self.last_status = None
        self.log = deque(maxlen=200)     # (direction, text) for diagnostics
        self._buf = b""

    @classmethod
    def open(cls, url, baud=115200, **kw):
        """Open PORT (a device path or any pyserial URL, e.g. 'loop://', 'socket://h:p')."""
        import serial
        try:
            port = serial.serial_for_url(url, baudrate=baud, timeout=0.05, write_timeout=2.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise GantryDisconnected(f"cannot open the gantry port {url!r}: {exc}") from None
        return cls(port, **kw)

    def close(self):
        try:
            self.port.close()
        except Exception:   # closing a dead port must not hide the original fault
            pass

    # ------------------------------------------------------------ bytes and lines

    def _write(self, data):
        import serial
        try:
            self.port.write(data)
            self.port.flush()
        except (serial.SerialException, OSError, _TermiosError) as exc:
            raise GantryDisconnected(f"gantry port lost while writing ({exc})") from None
        self.log.append((">", data.decode("latin-1").strip() or repr(data)))

    def _readline(self, deadline, waiting_for, timeout):
        import serial
        while b"\n" not in self._buf:
            if time.monotonic() > deadline:
                raise GantryTimeout(f"no reply from the gantry within {timeout:g} s while waiting "
                                    f"for {waiting_for}")
            try:
                chunk = self.port.read(max(1, self.port.in_waiting))
            except (serial.SerialException, OSError, _TermiosError) as exc:
                raise GantryDisconnected(f"gantry port lost while waiting for {waiting_for} "
                                         f"({exc})") from None
            self._buf += chunk
        line, _, self._buf = self._buf.partition(b"\n")
        text = line.decode("latin-1").strip()
        if text:
            self.log.append(("<", text))
        return text

    def _note(self, text):
        """Bookkeeping common to every line received; returns a Status for reports."""
        if text.startswith("<") and text.endswith(">"):
            st = parse_status(text)
            if st.wco is not None:
                self.wco = st.wco
            self.last_status = st
            return st
        return None

    # ------------------------------------------------------------ protocol

    def reset(self, timeout=None):
        """Soft reset (0x18) and wait for the startup banner; returns the version."""
        self._buf = b""
        self._write(SOFT_RESET)
        timeout = timeout or self.reply_timeout
        deadline = time.monotonic() + timeout
        while True:
            text = self._readline(deadline, "the startup banner after a soft reset", timeout)
            m = BANNER.match(text)
            if m:
                self.version = m.group(1)
                return self.version
            self._note(text)

    def command(self, line, timeout=None):
        """Send one block; return the informational lines before its `ok`."""
        self._write(line.encode("ascii") + b"\n")
        timeout = timeout or self.reply_timeout
        deadline = time.monotonic() + timeout
        info = []
        while True:
            text = self._readline(deadline, f"the reply to {line!r}", timeout)
            if text == "ok":
                return info
            if text.startswith("error:"):
                raise GrblCommandError(line, _code(text))
            if text.startswith("ALARM:"):
                c = _code(text)
                raise GantryAlarm(f"GRBL raised ALARM:{c} after {line!r} ({alarm_text(c)})")
            if BANNER.match(text):
                raise GantryError(f"the gantry controller reset itself while running {line!r}")
            if self._note(text) is None and text:
                info.append(text)

    def status(self, timeout=None):
        """Ask for a status report (`?`) and return it."""
        self._write(STATUS)
        timeout = timeout or self.reply_timeout
        deadline = time.monotonic() + timeout
        while True:
            text = self._readline(deadline, "a status report ('?')", timeout)
            st = self._note(text)
            if st is not None:
                return st
            if text.startswith("ALARM:"):
                c = _code(text)
                raise GantryAlarm(f"GRBL raised ALARM:{c} ({alarm_text(c)})")
            if BANNER.match(text):
                raise GantryError("the gantry controller reset itself unexpectedly")

    def work_position(self, st):
        if st.wpos is not None:
            return st.wpos
        if st.mpos is not None and self.wco is not None:
            return tuple(m - w for m, w in zip(st.mpos, self.wco))
        return None

    def wait_idle(self, timeout, target=None):
        """Poll `?` until Idle (and at `target`, {axis: pos}, when positions are reported)."""
        deadline = time.monotonic() + timeout
        idle_elsewhere = 0
        while True:
            st = self.status(timeout=min(self.reply_timeout, max(0.05, deadline - time.monotonic())))
            if st.base == "Alarm":
                raise GantryAlarm(f"the gantry entered the Alarm state ({st.raw})")
            if st.base == "Idle":
                off = self._off_target(st, target)
                if off is None:
                    return st
                idle_elsewhere += 1
                if idle_elsewhere >= 3:
                    raise GantryError(f"the gantry is Idle but not at the target: {off}")
            if time.monotonic() > deadline:
                raise GantryTimeout(f"the gantry did not reach Idle within {timeout:g} s "
                                    f"(last report {st.raw})")
            time.sleep(self.poll_interval)

    def _off_target(self, st, target):
        if not target:
            return None
        pos = self.work_position(st)
        if pos is None:
            return None
        bad = []
        for ax, want in target.items():
            i = self.axes.index(ax)
            if i < len(pos) and abs(pos[i] - want) > self.tolerance:
                bad.append(f"{ax} {pos[i]:.3f} instead of {want:.3f}")
        return ", ".join(bad) or None

    # ------------------------------------------------------------ rig operations

    def connect(self, timeout=None):
        """Soft reset, wait for the banner, and read the state. Returns the Status."""
        self.reset(timeout)
        return self.status()

    def home(self, timeout=120.0):
        self.command("$H", timeout=timeout)

    def setup(self):
        """Millimetre units (GRBL applies them to every axis) and absolute distances."""
        self.command("G21 G90")

    def move_to(self, positions, feed=None, timeout=120.0):
        """Absolute move (G90 G0, or G1 with a feed) and wait until Idle at the target."""
        self.command(gcode_move(positions, feed))
        return self.wait_idle(timeout, target=positions)

    def feed_hold(self):
        self._write(FEED_HOLD)

    def cycle_start(self):
        self._write(CYCLE_START)

    def stop(self, timeout=None):
        """Stop safely after a fault: feed hold, wait for the hold, then soft reset.

        Best effort (the fault may be a dead port); returns what was done, for messages.
        A reset after a completed hold keeps the machine position (no ALARM:3).
        """
        timeout = min(2.0, self.reply_timeout) if timeout is None else timeout
        done = []
        try:
            self.feed_hold()
            done.append("feed hold sent")
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                try:
                    st = self.status(timeout=max(0.05, min(0.5, deadline - time.monotonic())))
                except GantryTimeout:
                    break
                if st.state in ("Hold:0", "Idle", "Alarm") or st.base in ("Idle", "Alarm"):
                    break
                time.sleep(self.poll_interval)
            try:
                self.reset(timeout)
                done.append("soft reset done")
            except GantryTimeout:
                done.append("soft reset sent, no banner came back")
        except GantryDisconnected:
            done.append("the port is gone, the gantry could not be told to stop")
        except GantryError as exc:
            done.append(f"stopping failed ({exc})")
        return "; ".join(done) or "nothing could be sent"


def _code(text):
    try:
        return int(text.split(":", 1)[1])
    except (IndexError, ValueError):
        return -1
