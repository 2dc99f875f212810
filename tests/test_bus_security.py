"""Access control with Zenoh's own mechanisms, over real sessions: the robot bridge as its own process
listening on TLS with client certificates (mTLS) and the access-control rules of its bus config;
certificates made by scripts/make-test-certs.sh. What is checked is delivery (the bridge's counts and
the posture it applies), not whether a session opened: a refused peer can still open a session."""
from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from retarget.robot_hand import RobotHand, RobotHandConfig
from teleop.bus import BusConfig, free_port
from teleop.command_sender import CommandSender
from tracker.errors import InputError
from tracker.paths import REPO_ROOT

HAND = REPO_ROOT / "configs" / "hands" / "default.yaml"

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is needed to make test certificates")


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    subprocess.run(["bash", str(REPO_ROOT / "scripts" / "make-test-certs.sh"), str(d), "robot", "pipeline",
                    "operator", "intruder"], check=True, capture_output=True)
    other = tmp_path_factory.mktemp("other-ca")  # a stranger: a certificate of another authority
    subprocess.run(["bash", str(REPO_ROOT / "scripts" / "make-test-certs.sh"), str(other), "pipeline"], check=True,
                   capture_output=True)
    return d, other


def _client_yaml(path, endpoint, ca, name, cert_dir):
    path.write_text(yaml.safe_dump({
        "mode": "peer", "connect": [endpoint], "session": "sec",
        "tls": {"root_ca_certificate": str(ca), "connect_certificate": str(cert_dir / f"{name}.pem"),
                "connect_private_key": str(cert_dir / f"{name}.key"), "enable_mtls": True,
                "verify_name_on_connect": False}}))
    return BusConfig.load(path)


@pytest.fixture(scope="module")
def secure_bridge(certs, tmp_path_factory):
    d, other = certs
    tmp = tmp_path_factory.mktemp("bus")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    robot_yaml = tmp / "robot.yaml"
    robot_yaml.write_text(yaml.safe_dump({
        "mode": "peer", "listen": [endpoint], "session": "sec",
        "tls": {"root_ca_certificate": str(d / "ca.pem"), "listen_certificate": str(d / "robot.pem"),
                "listen_private_key": str(d / "robot.key"), "enable_mtls": True},
        "acl": {"pipelines": ["pipeline"], "viewers": ["operator"]}}))
    proc = subprocess.Popen([sys.executable, "-m", "teleop.cli", "robot", "--hand", str(HAND), "--bus", str(robot_yaml),
                             "--timeout-ms", "300", "--exit-with-parent"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    hand = RobotHand(RobotHandConfig.load(HAND))
    buses = {name: _client_yaml(tmp / f"{name}.yaml", endpoint, d / "ca.pem", name, d)
             for name in ("pipeline", "operator", "intruder")}
    buses["stranger"] = _client_yaml(tmp / "stranger.yaml", endpoint, other / "ca.pem", "pipeline", other)
    pipeline = CommandSender(buses["pipeline"], hand.name, hand.actuated, name="pipeline")
    t0 = time.monotonic()
    while not pipeline.robot_ready():
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() - t0 < 30, "the secure bridge did not come up for the authorised pipeline"
        time.sleep(0.2)
    yield hand, buses, pipeline
    pipeline.close()
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=10)


def _status(sender, timeout=2.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        st = sender.latest_status()
        if st is not None:
            return st
        time.sleep(0.02)
    return None


def test_the_authorised_pipeline_commands_the_robot(secure_bridge):
    hand, _, pipeline = secure_bridge
    from teleop.pipeline import await_delivery, commands_received

    before = pipeline.robot_info()
    for _ in range(10):
        pipeline.send(hand.safe)
        time.sleep(0.02)
    info = await_delivery(pipeline, commands_received(before) + 10, timeout_s=5.0)
    assert info["accepted"] - before["accepted"] == 10
    assert info["active_sender"]["name"] == "pipeline"


@pytest.mark.parametrize("who", ["intruder", "operator", "stranger"])
def test_an_unauthorised_session_moves_nothing(secure_bridge, who):
    """intruder: a certificate of the right authority but no role; operator: a viewer; stranger:
    another authority's certificate. Their commands (with a takeover request) never reach the servo."""
    hand, buses, pipeline = secure_bridge
    from teleop.pipeline import await_delivery, commands_received

    # the pipeline holds the robot at the safe posture; its command counted before the baseline
    # is taken (a count that came in late would otherwise read as the intruder's)
    first = pipeline.robot_info()
    pipeline.send(hand.safe)
    before = await_delivery(pipeline, commands_received(first) + 1, timeout_s=5.0)
    assert commands_received(before) >= commands_received(first) + 1
    j = 1
    q = hand.safe.copy()
    q[j] = hand.lower[j] + 0.05
    bad = CommandSender(buses[who], hand.name, hand.actuated, name=who, takeover=True)
    try:
        time.sleep(1.0)  # time to connect (or to be refused)
        for _ in range(20):
            bad.send(q)
            time.sleep(0.02)
        time.sleep(0.4)  # the pipeline is silent now: without access control the bad sender would win
        info = pipeline.robot_info()
        assert info["accepted"] == before["accepted"], info
        assert sum(info["rejected"].values()) == sum(before["rejected"].values())  # never even arrived
        assert info["active_sender"]["name"] == "pipeline"
        st = _status(pipeline)
        applied = np.array([jj.position for jj in st.applied.joints])
        assert abs(applied[j] - hand.safe[j]) < 1e-6  # the robot did not move towards q
    finally:
        bad.close()


def test_through_a_router_only_the_robot_publishes_status_and_only_the_pipeline_commands(certs):
    """A Zenoh router with mTLS and the ACL (peers do not forward, routers do: this is where the
    rules on status matter): each identity puts on the command and the status key; what arrives?"""
    d, _ = certs
    ep = f"tls/127.0.0.1:{free_port()}"

    def tls(side, name):
        t = {"root_ca_certificate": str(d / "ca.pem"), f"{side}_certificate": str(d / f"{name}.pem"),
             f"{side}_private_key": str(d / f"{name}.key"), "enable_mtls": True}
        if side == "connect":
            t["verify_name_on_connect"] = False
        return t

    router = BusConfig(mode="router", listen=[ep], session="s", tls=tls("listen", "robot"),
                       acl={"pipelines": ["pipeline"], "viewers": ["operator"], "robots": ["robot"]}).open()
    names = ("robot", "pipeline", "operator", "intruder")
    s = {n: BusConfig(mode="client", connect=[ep], session="s", tls=tls("connect", n)).open() for n in names}
    # the listeners are sessions of their own: a session's own puts reach its own subscribers locally
    s["bridge"] = BusConfig(mode="client", connect=[ep], session="s", tls=tls("connect", "robot")).open()
    s["watcher"] = BusConfig(mode="client", connect=[ep], session="s", tls=tls("connect", "pipeline")).open()
    bus = BusConfig(session="s")
    cmd, st = bus.command_key("h"), bus.status_key("h")
    seen = {("bridge", cmd): set(), ("watcher", st): set(), ("operator", st): set()}
    subs = [s[who].declare_subscriber(key, lambda x, k=(who, key): seen[k].add(x.payload.to_bytes().decode()))
            for who, key in seen]
    try:
        # every identity puts on both keys, round after round, until what must arrive has (the
        # subscriptions take a moment to reach the router); then a last pause for any forged put
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            for who in names:
                for key in (cmd, st):
                    s[who].put(key, who.encode())
            time.sleep(0.2)
            if "pipeline" in seen[("bridge", cmd)] and "robot" in seen[("watcher", st)] and \
                    "robot" in seen[("operator", st)]:
                break
        time.sleep(0.5)
        assert seen[("bridge", cmd)] == {"pipeline"}  # not the operator, the intruder, nor another robot
        assert seen[("watcher", st)] == {"robot"}  # a forged status from anyone else never arrives
        assert seen[("operator", st)] - {"operator"} == {"robot"}  # a viewer watches (its own put is local)
    finally:
        for sub in subs:
            sub.undeclare()
        for x in s.values():
            x.close()
        router.close()


def test_secure_config_errors_name_the_file_and_field(tmp_path):
    p = tmp_path / "bus.yaml"
    for doc, match in (({"tls": {"root_ca_certificate": "nope/ca.pem"}}, r"field 'tls.root_ca_certificate': file not found"),
                       ({"acl": {"pipelines": []}}, "acl.pipelines must name at least one identity"),
                       ({"acl": {"drivers": ["x"]}}, r"unknown role\(s\) \['drivers'\]"),
                       ({"acl": {"pipelines": ["p"]}, "access_control": {"enabled": True}}, "not both"),
                       ({"auth": {"user": "a", "pass": "b"}}, r"auth: unknown key\(s\) \['pass'\]"),
                       ({"mode": "router"}, "a router must listen somewhere")):
        p.write_text(yaml.safe_dump(doc))
        with pytest.raises(InputError, match=match) as e:
            BusConfig.load(p)
        assert str(p) in str(e.value)


def test_the_shipped_secure_example_loads_with_test_certificates(certs, tmp_path):
    """configs/bus/secure.yaml with certificates where `make certs` puts them."""
    d, _ = certs
    repo = tmp_path / "repo"
    (repo / "configs" / "bus").mkdir(parents=True)
    shutil.copytree(d, repo / "certs")
    for name in ("secure.yaml", "secure-pipeline.yaml"):
        shutil.copy(REPO_ROOT / "configs" / "bus" / name, repo / "configs" / "bus" / name)
        cfg = BusConfig.load(repo / "configs" / "bus" / name)
        assert cfg.tls["enable_mtls"] is True and cfg.tls["root_ca_certificate"].endswith("certs/ca.pem")
    assert BusConfig.load(repo / "configs" / "bus" / "secure.yaml").acl["pipelines"] == ["pipeline"]
