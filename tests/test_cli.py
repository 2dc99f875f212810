import json
import os
import subprocess
import sys

import pytest

from teleop.cli import build_parser, main

from .conftest import assert_delivered


def _subcommands(parser, prefix=()):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield prefix + (name,)
                yield from _subcommands(sub, prefix + (name,))


def test_every_command_has_help(capsys):
    cmds = list(_subcommands(build_parser()))
    assert ("render",) in cmds and ("frames", "info") in cmds and ("demo",) in cmds
    for cmd in [()] + cmds:
        with pytest.raises(SystemExit) as e:
            main(list(cmd) + ["--help"])
        assert e.value.code == 0
        assert "usage: teleop" in capsys.readouterr().out


def test_render_then_info(tmp_path, capsys):
    assert main(["render", "--frames", "3", "--out", str(tmp_path / "r"), "--motion", "gestures", "--previews", "1"]) == 0
    capsys.readouterr()
    assert (tmp_path / "r" / "preview" / "000000.png").is_file()
    assert main(["frames", "info", str(tmp_path / "r"), "--json", "--preview", str(tmp_path / "p.png")]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["frames"] == 3 and info["resolution"] == [640, 480] and info["hand_frames"] == 3
    assert info["frames_with_groundtruth"] == 3 and info["hand_pixels"]["min"] > 1000
    assert (tmp_path / "p.png").is_file()


def test_bad_input_is_a_clear_error_not_a_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "teleop.cli", "frames", "info", str(tmp_path / "missing")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "frames directory not found" in r.stderr and "Traceback" not in r.stderr


def test_mesh_export(tmp_path, capsys):
    assert main(["mesh", "--out", str(tmp_path / "fist.obj"), "--gesture", "fist"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["watertight"] and out["faces"] > 10000


def test_demo_json(tmp_path, capsys):
    """The main job end to end: camera process → tracker → retargeter → Zenoh → robot bridge process."""
    assert main(["demo", "--seconds", "2", "--json"]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("frames", "fps", "tracking_fraction", "commands_sent", "commands_received", "e2e_ms"):
        assert key in s
    # it ran for the 2 s asked (the frame rate itself is the benchmarks' business: a loaded CI
    # machine has run it at half speed) and tracked the hand
    assert s["frames"] >= 20 and s["frames"] == s["commands_sent"] and s["tracking_fraction"] > 0.9
    assert 1.9 <= (s["frames"] - 1) / s["fps"] <= 2.6
    assert_delivered(s["commands_sent"], s["commands_received"])
    assert sum(s["commands_rejected"].values()) == 0
    assert s["e2e_ms"]["p50"] is not None and s["e2e_ms"]["p50"] > 0
    # the CPU latency request is the default; it is held where the machine allows it
    assert s["cpu_latency"]["requested_us"] == 0
    assert s["cpu_latency"]["held"] == os.access("/dev/cpu_dma_latency", os.W_OK)


def test_run_without_bridge_needs_a_bus(capsys):
    assert main(["run", "--source", "synthetic:frames=2", "--no-bridge"]) == 2
