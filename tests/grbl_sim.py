"""A simulated GRBL 1.1 gantry on a real pseudo-terminal, for tests without hardware.

The device end is the pty master, served by a thread; the client opens the slave with
real pyserial (`sim.port`). It speaks the line protocol (`ok`, `error:N`, `ALARM:N`,
`[MSG:...]`), answers the realtime bytes `?` (status report), `!` (feed hold), `~`
(cycle start) and 0x18 (soft reset, answered by the banner), takes time to move (Run
until the move is done, then Idle), homes with `$H`, and fires a camera on the rising
edge of a trigger output (M8, or M62/M64 P0): it writes a small float EXR, whose pixels
hold the machine position at the moment of the trigger, into the incoming folder in two
chunks (so the reader must wait for a stable size).

Faults are injected by matching received lines: `inject("mute", r"^G90 G0", nth=3)`
stops all replies from the third move on; "error" answers error:code instead of
executing; "alarm" raises ALARM:code instead of executing; "limit" accepts the move and
raises ALARM:code half way through it (a hard limit); "short" ends the move half way
while reporting Idle (lost steps); "disconnect" closes the pty master; "no_camera"
makes the camera ignore that trigger.

Holding the device, so that a test does not depend on the machine's speed:
`hold_moves_after(n)` makes the first move that starts after n camera triggers run
(state Run) without end; `held` is set when it starts. It ends with the test's
`release()` (the move then completes) or with the client's feed hold or soft reset (a
cancel), which also ends the hold; a feed hold before the move starts disarms it. A test
that must cancel mid-plan waits for `held` (or, from another process, for the file
`hold_moves_after(n, flag=PATH)` creates when the hold starts), then sends its signal:
the run cannot have finished first, however slow the machine.
"""

import os
import re
import select
import shutil
import tempfile
import threading
import time
import tty
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BANNER = b"\r\nGrbl 1.1h ['$' for help]\r\n"
WORD = re.compile(r"([A-Z])([-+]?(?:\d+\.?\d*|\.\d+))")


@dataclass
class Fault:
    kind: str
    match: str
    nth: int = 1
    code: int = 1
    seen: int = 0
    done: bool = False


def write_exr(path, pixels):
    import OpenImageIO as oiio
    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, oiio.FLOAT)
    out = oiio.ImageOutput.create(str(path))
    assert out is not None, oiio.geterror()
    assert out.open(str(path), spec), out.geterror()
    assert out.write_image(pixels.astype(np.float32)), out.geterror()
    out.close()


def read_exr(path):
    """The float pixels (H, W, C) of an image write_exr (or the camera) made."""
    import OpenImageIO as oiio
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    try:
        return inp.read_image(format="float")
    finally:
        inp.close()


class GrblSim:
    def __init__(self, incoming, axes="XYZA", speed=3000.0, min_move_time=0.03,
                 homing_time=0.05, require_homing=True, trigger_outputs=("M8", "M62 P0", "M64 P0"),
                 camera_delay=0.02, chunk_delay=0.05, size=8):
        self.incoming = Path(incoming)
        self.axes = axes
        self.speed, self.min_move_time, self.homing_time = speed, min_move_time, homing_time
        self.require_homing = require_homing
        self.trigger_outputs = set(trigger_outputs)
        self.camera_delay, self.chunk_delay, self.size = camera_delay, chunk_delay, size
        self.faults = []
        self.lines = []            # every line received, in order
        self.realtime = []         # every realtime byte received
        self.fired = []            # machine position at each camera trigger
        self.photos = []           # files the camera wrote
        self.resets = 0
        self._tmp = Path(tempfile.mkdtemp(prefix="grblsim-"))
        self._pos = np.zeros(len(axes))
        self._segs = []            # (t0, t1, p0, p1)
        self._held = None          # remaining target while in feed hold
        self._homed = False
        self._alarm = require_homing
        self._homing_until = None
        self._relative = False
        self._feed = None
        self._outputs = set()
        self._rx = b""
        self._queue = []
        self._pending = None
        self._muted = False
        self._reports = 0
        self._camera_threads = []
        self._camera_off_once = False
        self._limit = None         # (time, code) of a pending hard-limit alarm
        self._short_once = False
        self._limit_code = None
        self._stop = False
        self._hold_after = None    # hold the first move after this many triggers
        self._hold_flag = None     # a file created when that hold starts
        self._release = None       # a release() the device loop has still to apply
        self.held = threading.Event()
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ test API

    def inject(self, kind, match, nth=1, code=1):
        assert kind in ("mute", "error", "alarm", "limit", "short", "disconnect", "no_camera")
        self.faults.append(Fault(kind, match, nth, code))

    def hold_moves_after(self, n_fired, flag=None):
        """Hold the first move that starts once n_fired triggers have fired (see the module doc);
        flag: a file created when the hold starts."""
        self.held.clear()
        self._hold_after, self._hold_flag = n_fired, flag

    def release(self, hold_after=None):
        """End the hold: the held move completes; hold_after re-arms for a later move.

        Applied by the device thread (the only one that changes the motion state).
        """
        self.held.clear()
        self._release = ("release", hold_after)

    def close(self):
        self._stop = True
        self._thread.join(timeout=5)
        for t in self._camera_threads:
            t.join(timeout=5)
        for fd in (self.master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self._slave = None
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------ device loop

    def _send(self, data):
        if self.master is None or self._muted:
            return
        if isinstance(data, str):
            data = data.encode("ascii")
        try:
            os.write(self.master, data)
        except OSError:
            pass

    def _line(self, text):
        self._send(text + "\r\n")

    def _loop(self):
        while not self._stop and self.master is not None:
            wait = 0.003 if (self._pending or self._queue) else 0.02
            try:
                r, _, _ = select.select([self.master], [], [], wait)
                data = os.read(self.master, 1024) if r else b""
            except (OSError, ValueError):
                break
            for b in data:
                if self.master is None:
                    return
                self._byte(bytes([b]))
            self._advance()

    def _byte(self, b):
        if self._muted:
            return
        if b in (b"?", b"!", b"~", b"\x18"):
            self.realtime.append(b)
            {b"?": self._status, b"!": self._feed_hold, b"~": self._cycle_start,
             b"\x18": self._reset}[b]()
        elif b in (b"\n", b"\r"):
            if self._rx:
                self._queue.append(self._rx.decode("ascii", "replace"))
                self._rx = b""
        else:
            self._rx += b

    def _advance(self):
        now = time.monotonic()
        if self._release is not None:
            _, self._hold_after = self._release
            self._release = None
            self._segs = [(min(t0, now), now + self.min_move_time if np.isinf(t1) else t1, p0, p1)
                          for t0, t1, p0, p1 in self._segs]
        if self._limit is not None and now >= self._limit[0]:
            code, self._limit = self._limit[1], None
            self._pos = self._position(now)
            self._segs, self._pending, self._queue = [], None, []
            self._alarm, self._homed = True, False
            self._line(f"ALARM:{code}")
        p = self._pending
        if p is not None:
            if p.get("wait_motion"):
                if self._held is not None or now < self._motion_end():
                    return
                p["wait_motion"] = False
                p["until"] = now + p.get("dwell", 0.0)
            if now < p["until"]:
                return
            self._pending = None
            if p.get("then"):
                p["then"]()
            self._line("ok")
        while self._pending is None and self._queue and not self._muted and self.master is not None:
            self._execute(self._queue.pop(0))

    # ------------------------------------------------------------ motion model

    def _motion_end(self):
        return self._segs[-1][1] if self._segs else 0.0

    def _position(self, now=None):
        now = time.monotonic() if now is None else now
        pos = self._pos
        for t0, t1, p0, p1 in self._segs:
            if now >= t1:
                pos = p1
            elif now >= t0:
                return p0 + (p1 - p0) * (now - t0) / (t1 - t0)
            else:
                return pos
        return pos

    def _state(self):
        now = time.monotonic()
        if self._alarm:
            return "Alarm"
        if self._homing_until is not None:
            return "Home"
        if self._held is not None:
            return "Hold:0"
        if self._segs and now < self._motion_end():
            return "Run"
        if self._segs:      # all done: settle
            self._pos = self._segs[-1][3]
            self._segs = []
        return "Idle"

    def _status(self):
        state = self._state()
        pos = self._position()
        fields = [state, "MPos:" + ",".join(f"{x:.3f}" for x in pos), "FS:0,0"]
        if self._reports % 10 == 0:
            fields.append("WCO:" + ",".join("0.000" for _ in self.axes))
        self._reports += 1
        self._line("<" + "|".join(fields) + ">")

    def _feed_hold(self):
        self._end_hold(disarm=True)
        if self._state() == "Run":
            now = time.monotonic()
            self._held = self._segs[-1][3]
            self._pos = self._position(now)
            self._segs = []

    def _cycle_start(self):
        if self._held is not None:
            target, self._held = self._held, None
            self._add_move(target)

    def _end_hold(self, disarm=False):
        """A feed hold or a reset ends a test's hold: the held move stops like any other.

        disarm (a feed hold, the first byte of a cancel): also a hold whose move has not
        started, so a cancel that lands between moves never leaves the resume held. A reset
        alone (every client sends one on connecting) keeps it armed.
        """
        if disarm or self.held.is_set():
            self._hold_after = None
            self.held.clear()

    def _reset(self):
        self.resets += 1
        self._end_hold()
        state = self._state()
        self._rx, self._queue, self._pending = b"", [], None
        alarm_code = {"Run": 3, "Home": 6}.get(state)
        self._pos = self._position()
        self._segs, self._held, self._homing_until = [], None, None
        self._outputs = set()
        if alarm_code:
            self._line(f"ALARM:{alarm_code}")
            self._alarm, self._homed = True, False
        self._alarm = self._alarm or (self.require_homing and not self._homed)
        self._send(BANNER)
        if self._alarm:
            self._line("[MSG:'$H'|'$X' to unlock]")

    def _add_move(self, target, feed=None):
        now = time.monotonic()
        start = max(now, self._motion_end())
        p0 = self._segs[-1][3] if self._segs else self._position(now)
        dist = float(np.linalg.norm(target - p0))
        rate = self.speed if feed is None else feed / 60.0
        dur = max(self.min_move_time, dist / rate)
        end = start + dur
        if self._hold_after is not None and len(self.fired) >= self._hold_after and not self.held.is_set():
            end = np.inf                   # runs until release(), a feed hold or a reset
            self.held.set()
            if self._hold_flag is not None:
                Path(self._hold_flag).touch()
        self._segs.append((start, end, p0.copy(), target.copy()))

    # ------------------------------------------------------------ line execution

    def _execute(self, line):
        self.lines.append(line)
        for f in self.faults:
            if not f.done and re.search(f.match, line):
                f.seen += 1
                if f.seen == f.nth:
                    f.done = True
                    if self._fault(f, line):
                        return
        text = line.strip().upper().replace(" ", "")
        if text.startswith("$"):
            return self._system(text)
        if self._alarm:
            return self._line("error:9")
        self._gcode(text)

    def _fault(self, f, line):
        """Apply an injected fault; True when the line must not be executed."""
        if f.kind == "mute":
            self._muted = True
            return True
        if f.kind == "error":
            self._line(f"error:{f.code}")
            return True
        if f.kind == "alarm":
            self._pos = self._position()
            self._segs = []
            self._alarm, self._homed = True, False
            self._line(f"ALARM:{f.code}")
            return True
        if f.kind == "disconnect":
            fd, self.master = self.master, None
            os.close(fd)
            return True
        if f.kind == "no_camera":
            self._camera_off_once = True
        if f.kind == "limit":
            self._limit_code = f.code
        if f.kind == "short":
            self._short_once = True
        return False

    def _system(self, text):
        if text == "$H":
            self._alarm = False
            self._homing_until = time.monotonic() + self.homing_time

            def homed():
                self._homing_until = None
                self._pos = np.zeros(len(self.axes))
                self._homed = True
            self._pending = {"until": self._homing_until, "then": homed}
        elif text == "$X":
            self._alarm = False
            self._line("[MSG:Caution: Unlocked]")
            self._line("ok")
        elif text in ("$$", "$I", "$G", "$#"):
            self._line("[VER:1.1h.20190830:sim]" if text == "$I" else "[MSG:sim]")
            self._line("ok")
        else:
            self._line("error:3")

    def _gcode(self, text):
        words = WORD.findall(text)
        if "".join(a + b for a, b in words) != text:
            return self._line("error:1")
        target = None
        motion, dwell, outputs = None, None, []
        gs = [float(v) for k, v in words if k == "G"]
        ms = [int(float(v)) for k, v in words if k == "M"]
        vals = {k: float(v) for k, v in words if k not in "GM"}
        for g in gs:
            if g in (0, 1):
                motion = int(g)
            elif g == 4:
                dwell = vals.get("P")
                if dwell is None:
                    return self._line("error:28")
            elif g == 90:
                self._relative = False
            elif g == 91:
                self._relative = True
            elif g not in (20, 21, 17, 94):
                return self._line("error:20")
        for k in vals:
            if k not in self.axes and k not in "FPN":
                return self._line("error:20")
        for m in ms:
            if m in (8, 9, 62, 63, 64, 65, 2, 30):
                outputs.append(m)
            else:
                return self._line("error:20")
        if "F" in vals:
            self._feed = vals["F"]
        axis_words = {k: v for k, v in vals.items() if k in self.axes}
        if axis_words:
            if motion is None:
                motion = 0
            base = self._segs[-1][3] if self._segs else self._position()
            target = base.copy()
            for k, v in axis_words.items():
                i = self.axes.index(k)
                target[i] = base[i] + v if self._relative else v
            if motion == 1 and self._feed is None:
                return self._line("error:22")
            if self._short_once:
                self._short_once = False
                target = base + (target - base) / 2
            self._add_move(target, self._feed if motion == 1 else None)
            if self._limit_code is not None:
                t0, t1 = self._segs[-1][:2]
                self._limit, self._limit_code = ((t0 + t1) / 2, self._limit_code), None
        if outputs:
            p = vals.get("P", 0.0)
            names = []
            for m in outputs:
                on = m in (8, 62, 64)
                name = "M8" if m in (8, 9) else f"M{62 if m in (62, 63) else 64} P{int(p)}"
                names.append((name, on))
            self._pending = {"wait_motion": True, "then": lambda: self._set_outputs(names)}
            return
        if dwell is not None:
            self._pending = {"wait_motion": True, "dwell": dwell}
            return
        self._line("ok")

    def _set_outputs(self, names):
        for name, on in names:
            if on and name not in self._outputs:
                self._outputs.add(name)
                if name in self.trigger_outputs:
                    self._fire()
            elif not on:
                self._outputs.discard(name)
                # M9 turns every coolant output off; M63/M65 just that pin

    # ------------------------------------------------------------ the camera

    def _fire(self):
        pos = self._position().copy()
        self.fired.append(pos)
        if self._camera_off_once:
            self._camera_off_once = False
            return
        n = len(self.fired)
        t = threading.Thread(target=self._photo, args=(n, pos), daemon=True)
        self._camera_threads.append(t)
        t.start()

    def _photo(self, n, pos):
        time.sleep(self.camera_delay)
        px = np.empty((self.size, self.size, len(self.axes)), np.float32)
        px[:] = pos
        tmp = self._tmp / f"IMG_{n:04d}.exr"
        write_exr(tmp, px)
        data = tmp.read_bytes()
        dest = self.incoming / tmp.name
        half = len(data) // 2
        with open(dest, "wb") as f:         # written in two chunks, like a slow download
            f.write(data[:half])
            f.flush()
            time.sleep(self.chunk_delay)
            f.write(data[half:])
        self.photos.append(dest)
