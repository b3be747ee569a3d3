"""robots.fake_ur.server: the URScript program's end, the dashboard answers (no network)."""

from __future__ import annotations

from adaptforce.robots.fake_ur.server import _program_end

from ..helpers import _fake


def test_program_end_is_the_top_level_end():
    text = "def prog():\n  def inner():\n  end\n  x = 1\nend\nrest"
    assert text[:_program_end(text)].endswith("x = 1\nend\n")
    assert _program_end("def prog():\n  x = 1\n") is None


def test_fake_dashboard_answers_as_a_ur_controller():
    """The dashboard answers the fake gives (no network): fixed replies, state, actions, hang-up."""
    from adaptforce.robots.fake_ur.server import FakeURServer

    server = FakeURServer(_fake())
    expected = {
        "is in remote control": ("true", False),
        "robotmode": ("Robotmode: RUNNING", False),
        "get loaded program": ("Loaded program: <unnamed>", False),
        "play": ("Failed to execute: play", False),
        "power on": ("Powering on", False),
        "power off": ("Powering off", False),
        "brake release": ("Brake releasing", False),
        "close popup": ("closing popup", False),
        "close safety popup": ("closing safety popup", False),
        "popup hello": ("showing popup", False),
        "isProgramSaved": ("true <unnamed>", False),  # commands are case-insensitive
        "safetystatus": ("Safetystatus: NORMAL", False),
        "stop": ("Stopped", False),
        "programstate": ("STOPPED <unnamed>", False),
        "quit": ("Disconnected", True),
        "no such command": ("could not understand: 'no such command'", False),
    }
    for command, answer in expected.items():
        assert server.dashboard_reply(command) == answer, command
    assert server.dashboard_reply("get serial number")[0].isdigit()
