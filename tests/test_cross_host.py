"""The pipeline and the robot bridge on two "machines": two Linux network namespaces joined by a
virtual Ethernet pair, so nothing travels over loopback. The robot listens on its own address;
`teleop run --no-bridge --bus FILE` connects to it from the other namespace. Needs root (or
CAP_NET_ADMIN) and iproute2; skips with the reason otherwise."""
import json
import os
import shutil
import subprocess
import sys

import pytest

from tracker.paths import REPO_ROOT

from .conftest import assert_delivered

HAND = REPO_ROOT / "configs" / "hands" / "default.yaml"


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


@pytest.fixture
def two_hosts():
    if shutil.which("ip") is None:
        pytest.skip("iproute2 ('ip') is not installed")
    tag = f"tl{os.getpid() % 100000}"
    robot, pipe = f"{tag}r", f"{tag}p"
    r = _ip("netns", "add", robot, check=False)
    if r.returncode != 0:
        pytest.skip(f"cannot create network namespaces here: {r.stderr.strip()}")
    try:
        _ip("netns", "add", pipe)
        _ip("link", "add", f"{tag}a", "netns", robot, "type", "veth", "peer", "name", f"{tag}b", "netns", pipe)
        for ns, dev, addr in ((robot, f"{tag}a", "10.231.7.1/24"), (pipe, f"{tag}b", "10.231.7.2/24")):
            _ip("-n", ns, "addr", "add", addr, "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield robot, pipe
    finally:
        for ns in (robot, pipe):
            _ip("netns", "del", ns, check=False)


def test_pipeline_reaches_a_robot_bridge_on_another_host(two_hosts, tmp_path):
    robot_ns, pipe_ns = two_hosts
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    bridge = subprocess.Popen(["ip", "netns", "exec", robot_ns, sys.executable, "-m", "teleop.cli", "robot",
                               "--hand", str(HAND), "--listen", "tcp/10.231.7.1:7447", "--session", "lab",
                               "--seconds", "60"], cwd=str(REPO_ROOT), env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        bus = tmp_path / "bus.yaml"
        bus.write_text("mode: peer\nconnect: [tcp/10.231.7.1:7447]\nsession: lab\n")
        run = subprocess.run(["ip", "netns", "exec", pipe_ns, sys.executable, "-m", "teleop.cli", "run",
                              "--source", "synthetic:frames=60,seed=2", "--bus", str(bus), "--no-bridge", "--json"],
                             cwd=str(REPO_ROOT), env=env, capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stderr[-2000:]
        out = json.loads(run.stdout.strip().splitlines()[-1])
        assert out["frames"] == 60 and not out["commands_rejected"]
        assert_delivered(out["commands_sent"], out["commands_received"])
        assert out["e2e_ms"]["p50"] is not None and out["e2e_ms"]["p50"] > 0
    finally:
        bridge.terminate()
        try:
            bridge.wait(timeout=10)
        except subprocess.TimeoutExpired:
            bridge.kill()
