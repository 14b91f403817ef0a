"""The keyboard hooks of a real cell: Linux input events through a pipe, typed keys through a pty, each
into `KeyboardSource` and the bounded teleop action."""

from __future__ import annotations

import os
import termios

import numpy as np
import pytest

from insertkit.lastmile.training.keyboard import (
    EV_KEY,
    INPUT_EVENT,
    EvdevEvents,
    TerminalEvents,
    parse_input_events,
)
from insertkit.lastmile.training.teleop import (
    KeyboardSource,
    KeyEvent,
    TeleopConfig,
    TeleopError,
    teleop_action,
)

EV_SYN, EV_MSC = 0, 4
KEY_D, KEY_E, KEY_SPACE, KEY_F1 = 32, 18, 57, 59


def _event(kind: int, code: int, value: int, t: float = 0.0) -> bytes:
    return INPUT_EVENT.pack(int(t), int((t % 1) * 1e6), kind, code, value)


def _key(code: int, value: int, t: float = 0.0) -> bytes:
    # what a USB keyboard sends per key change: the scan code, the key, a sync report
    return _event(EV_MSC, 4, 0x70000 + code, t) + _event(EV_KEY, code, value, t) + _event(EV_SYN, 0, 0, t)


def test_input_events_parse_presses_and_releases_and_skip_the_rest():
    data = _key(KEY_SPACE, 1) + _key(KEY_SPACE, 2) + _key(KEY_F1, 1) + _key(KEY_D, 1) + _key(KEY_SPACE, 0)
    events, tail = parse_input_events(data + data[:7])
    assert events == [KeyEvent("space", True), KeyEvent("d", True), KeyEvent("space", False)]
    assert tail == data[:7]  # a cut record waits for the rest


def test_evdev_stream_through_a_pipe_drives_the_deadman_and_the_twist():
    read_fd, write_fd = os.pipe()
    events = EvdevEvents(read_fd)
    source = KeyboardSource(events)
    try:
        assert source.poll().deadman is False
        stream = _key(KEY_SPACE, 1, 0.1) + _key(KEY_D, 1, 0.12) + _key(KEY_E, 1, 0.13)
        cut = len(stream) - INPUT_EVENT.size - 5  # a read may end inside a record (here the "e" press)
        os.write(write_fd, stream[:cut])
        first = source.poll()
        assert first.deadman and first.twist[0] == 1.0 and first.twist[2] == 0.0  # "e" not complete yet
        os.write(write_fd, stream[cut:] + _key(KEY_D, 2, 0.5))  # auto-repeat: still held
        held = source.poll()
        np.testing.assert_array_equal(held.twist, [1, 0, 1, 0, 0, 0])
        action = teleop_action(held, TeleopConfig())
        np.testing.assert_array_equal(action, [0.5, 0, 0.5, 0, 0, 0])  # clipped to the bound
        os.write(write_fd, _key(KEY_SPACE, 0, 0.6))
        released = source.poll()
        assert not released.deadman and teleop_action(released) is None  # the actor acts again at once
    finally:
        events.close()
        os.close(write_fd)


def test_a_missing_device_names_the_fix(tmp_path):
    with pytest.raises(TeleopError, match=r"no such file.*by-id"):
        EvdevEvents(tmp_path / "event99")


def test_terminal_keys_hold_while_repeating_and_release_after_the_hold():
    master, slave = os.openpty()
    before = termios.tcgetattr(slave)
    now = [0.0]
    events = TerminalEvents(slave, hold_s=0.5, clock=lambda: now[0])
    try:
        assert termios.tcgetattr(slave)[3] & termios.ICANON == 0  # cbreak: keys arrive unbuffered
        source = KeyboardSource(events)
        os.write(master, b" d")
        cmd = source.poll()
        assert cmd.deadman and cmd.twist[0] == 1.0
        now[0] = 0.4
        os.write(master, b"d")  # the terminal repeats the held key; the deadman's repeats stopped at 0
        cmd = source.poll()
        assert cmd.deadman and cmd.twist[0] == 1.0
        now[0] = 0.7  # space last seen 0.7 s ago: released; d 0.3 s ago: held
        cmd = source.poll()
        assert not cmd.deadman and cmd.twist[0] == 1.0
        now[0] = 1.0
        assert not source.poll().twist.any()
    finally:
        events.close()
        assert termios.tcgetattr(slave) == before  # the terminal is given back as it was
        os.close(master)
        os.close(slave)


def test_terminal_hold_must_be_positive():
    r, w = os.pipe()
    try:
        with pytest.raises(TeleopError, match="hold_s"):
            TerminalEvents(r, hold_s=0)
    finally:
        os.close(r)
        os.close(w)


@pytest.mark.parametrize(
    ("teleop", "needle"),
    [
        ("joystick", "use spacemouse, keyboard or keyboard:/dev/input/eventN"),
        ("keyboard:/nonexistent/event9", "by-id"),
    ],
)
def test_the_cli_refuses_an_unknown_or_missing_keyboard_in_one_line(tmp_path, capsys, teleop, needle):
    from tests.test_bad_input import _refused

    run = tmp_path / "run"
    _refused(
        ["train", "--policy", "residual_sac", "--steps", "10", "--logdir", str(run), "--teleop", teleop],
        capsys,
        needle,
    )
    assert not run.exists()
