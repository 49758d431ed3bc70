"""The GRBL client against a simulated GRBL 1.1 device on a real pseudo-terminal."""

from contextlib import contextmanager

import pytest

from grbl_sim import GrblSim
from ist_addon.acquire.errors import GantryAlarm, GantryDisconnected, GantryError, GantryTimeout
from ist_addon.acquire.grbl import GrblClient, GrblCommandError, parse_status


@pytest.fixture
def sim(tmp_path):
    with GrblSim(tmp_path, speed=500.0) as s:
        yield s


def client(sim, timeout=1.0):
    return GrblClient.open(sim.port, 115200, reply_timeout=timeout, poll_interval=0.01)


@contextmanager
def homed(sim, timeout=1.0):
    """A client connected to the sim and homed ($H), closed afterwards."""
    c = client(sim, timeout)
    try:
        c.connect()
        c.home(timeout=5)
        yield c
    finally:
        c.close()


def test_parse_status():
    st = parse_status("<Hold:0|MPos:1.000,-2.500,3.000|FS:0,0|WCO:0.500,0.000,0.000>")
    assert st.state == "Hold:0" and st.base == "Hold"
    assert st.mpos == (1.0, -2.5, 3.0) and st.wco == (0.5, 0.0, 0.0)


def test_banner_homing_and_move_polls_until_idle(sim):
    c = client(sim)
    try:
        st = c.connect()
        assert c.version == "1.1h"
        assert st.base == "Alarm"                   # homing required after reset
        with pytest.raises(GrblCommandError, match=r"error:9 .*alarm"):
            c.command("G0 X1")
        c.home(timeout=5)
        c.setup()
        st = c.move_to({"X": 120.0, "Y": 30.0, "A": 15.0}, timeout=5)
        assert st.base == "Idle" and st.mpos == (120.0, 30.0, 0.0, 15.0)
        states = [t for d, t in c.log if d == "<" and t.startswith("<")]
        assert any(t.startswith("<Run") for t in states)     # it really waited through Run
        assert states[-1].startswith("<Idle")
        assert sim.lines == ["G0 X1", "$H", "G21 G90", "G90 G0 X120.000 Y30.000 A15.000"]
        assert sim.realtime[0] == b"\x18"
    finally:
        c.close()


def test_error_replies_carry_grbl_meaning(sim):
    with homed(sim) as c:
        with pytest.raises(GrblCommandError, match=r"error:20 to 'G5' \(unsupported or invalid g-code"):
            c.command("G5")
        with pytest.raises(GrblCommandError, match="error:22.*feed rate has not yet been set"):
            c.command("G1 X10")
        with pytest.raises(GrblCommandError, match="error:3.*not recognized"):
            c.command("$Q")
        c.command("G1 X10 F6000")      # with a feed it is fine


def test_alarm_during_a_move(sim):
    sim.inject("alarm", r"^G90 G0", nth=1, code=1)
    with homed(sim) as c:
        with pytest.raises(GantryAlarm, match="ALARM:1 .*hard limit"):
            c.move_to({"X": 50.0}, timeout=5)


def test_no_reply_times_out(sim):
    sim.inject("mute", r"^G90 G0", nth=1)
    with homed(sim, timeout=0.3) as c:
        with pytest.raises(GantryTimeout, match="no reply .*'G90 G0 X5.000'"):
            c.move_to({"X": 5.0}, timeout=5)
        assert "no banner" in c.stop()


def test_disconnect_is_reported(sim):
    sim.inject("disconnect", r"^G90 G0", nth=1)
    with homed(sim) as c:
        with pytest.raises(GantryDisconnected, match="port lost"):
            c.move_to({"X": 5.0}, timeout=5)
        assert "port is gone" in c.stop()


def test_stop_holds_then_resets_and_keeps_position(sim):
    """Feed hold before the reset: GRBL keeps its position (no ALARM:3)."""
    with homed(sim) as c:
        c.command("G90 G0 X300")        # 0.6 s at the simulated speed
        assert c.status().base == "Run"
        assert c.stop() == "feed hold sent; soft reset done"
        i_hold, i_reset = sim.realtime.index(b"!"), len(sim.realtime) - 1
        assert sim.realtime[i_reset] == b"\x18" and i_hold < i_reset
        st = c.status()
        assert st.base == "Idle"                   # not Alarm: the position is trusted
        assert 0.0 < st.mpos[0] < 300.0           # stopped part way
        assert not any(t.startswith("ALARM") for d, t in c.log if d == "<")


def test_reset_in_motion_without_hold_raises_alarm_state(sim):
    """The sim behaves like GRBL: a reset while running loses position (ALARM:3)."""
    with homed(sim) as c:
        c.command("G90 G0 X300")
        c.reset()
        assert ("<", "ALARM:3") in c.log
        assert c.status().base == "Alarm"


def test_cannot_open_port():
    with pytest.raises(GantryDisconnected, match="cannot open the gantry port '/nonexistent/tty'"):
        GrblClient.open("/nonexistent/tty")


def test_hard_limit_while_waiting_for_idle(sim):
    """ALARM:1 arrives asynchronously during the status polls of a move."""
    sim.inject("limit", r"^G90 G0", nth=1, code=1)
    with homed(sim) as c:
        with pytest.raises(GantryAlarm, match="ALARM:1 .*hard limit"):
            c.move_to({"X": 200.0}, timeout=5)
        assert c.status().base == "Alarm"
        assert 0.0 < c.last_status.mpos[0] < 200.0


def test_idle_short_of_the_target_is_an_error(sim):
    """Lost steps: Idle, but MPos - WCO is not where the move was going."""
    sim.inject("short", r"^G90 G0", nth=1)
    with homed(sim) as c:
        with pytest.raises(GantryError, match=r"Idle but not at the target: X 50.000 instead of 100.000"):
            c.move_to({"X": 100.0}, timeout=5)


def test_feed_hold_and_cycle_start_resume_the_move(sim):
    with homed(sim) as c:
        c.command("G90 G0 X300")
        c.feed_hold()
        for _ in range(50):
            st = c.status()
            if st.state == "Hold:0":
                break
        assert st.state == "Hold:0" and st.mpos[0] < 300.0
        c.cycle_start()
        assert c.wait_idle(5, target={"X": 300.0}).mpos[0] == 300.0


def test_a_cancel_between_moves_disarms_the_test_hold(sim, tmp_path):
    """grbl_sim's hold (tests that cancel mid-plan): a reset on connecting keeps it armed; a
    feed hold that lands before the held move starts disarms it, so the resume is not held
    (the CI failure of session 9: the panel test's cancel came between moves, its resume
    then waited on a hold no one would end)."""
    flag = tmp_path / "held"
    sim.hold_moves_after(0, flag=flag)
    with homed(sim) as c:              # connect() soft-resets: still armed
        c.command("G90 G0 X10")
        assert sim.held.wait(2) and flag.exists() and c.status().base == "Run"
        assert c.stop() == "feed hold sent; soft reset done" and not sim.held.is_set()
    flag.unlink()
    sim.hold_moves_after(0, flag=flag)
    with homed(sim) as c:
        c.feed_hold()                  # the cancel, before any move
        c.reset()
        assert c.move_to({"X": 20.0}, timeout=5).mpos[0] == 20.0
        assert not sim.held.is_set() and not flag.exists()
