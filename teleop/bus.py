"""The Zenoh bus: sessions from config, the key expressions of a teleop session.

Defaults: peer mode on explicit loopback TCP endpoints, multicast scouting off. ``mode: client`` or
``router`` and other endpoints for several machines. Security (``configs/bus/secure.yaml``,
docs/configuration.md): a ``tls`` mapping goes to Zenoh's ``transport/link/tls`` (with
``enable_mtls: true`` both sides prove who they are by certificate), ``auth`` to
``transport/auth/usrpwd``, and ``acl`` (roles → identities, ``teleop.access``) or a raw
``access_control`` mapping to Zenoh's access control. Relative file names in ``tls`` and ``auth``
are relative to the config file.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from tracker.errors import InputError, load_yaml_mapping

BUS_KEYS = {"mode", "listen", "connect", "prefix", "session", "scouting", "tls", "lease_ms", "realtime_queue",
            "drop_wait_us", "auth", "acl", "access_control"}
AUTH_KEYS = {"user", "password", "dictionary_file"}


@dataclass
class BusConfig:
    mode: str = "peer"
    listen: list = field(default_factory=list)
    connect: list = field(default_factory=list)
    prefix: str = "teleop"
    session: str = "default"
    scouting: bool = False
    tls: dict = field(default_factory=dict)
    lease_ms: int | None = None  # how soon a hung peer counts as gone (Zenoh's default: 10 s)
    # Commands go at REAL_TIME priority with CongestionControl.DROP. Zenoh's defaults (a queue of one
    # batch, 1 ms before a drop) lost 55 of a burst of 200 commands (and 5 of 49 in a replay) when
    # the tx thread was starved of CPU. Four batches and 5 ms (well under a 33 ms frame period) carry
    # a burst whole; a truly stuck link still drops instead of stalling the pipeline.
    realtime_queue: int = 4  # batches
    drop_wait_us: int = 5000
    auth: dict = field(default_factory=dict)  # transport/auth/usrpwd: user, password, dictionary_file
    acl: dict = field(default_factory=dict)  # roles → identities (teleop.access)
    access_control: dict = field(default_factory=dict)  # Zenoh's own form, passed through

    @staticmethod
    def load(path) -> "BusConfig":
        from pathlib import Path

        doc = load_yaml_mapping(path, "bus config", BUS_KEYS)
        base = Path(path).resolve().parent
        for k in ("tls", "auth", "acl", "access_control"):
            if k in doc and not isinstance(doc[k], dict):
                raise InputError(f"{path}: field '{k}' must be a mapping")
        bad = sorted(set(doc.get("auth") or {}) - AUTH_KEYS)
        if bad:
            raise InputError(f"{path}: auth: unknown key(s) {bad} (known: {sorted(AUTH_KEYS)})")
        for section, keys in (("tls", None), ("auth", ("dictionary_file",))):
            for k, v in list((doc.get(section) or {}).items()):
                if isinstance(v, str) and (k.endswith(("_certificate", "_private_key")) if keys is None else k in keys):
                    f = Path(v) if Path(v).is_absolute() else base / v
                    if not f.is_file():
                        raise InputError(f"{path}: field '{section}.{k}': file not found: {f}")
                    doc[section][k] = str(f)
        cfg = BusConfig(**{k: v for k, v in doc.items()})
        if cfg.mode == "router" and not cfg.listen:
            raise InputError(f"{path}: field 'listen': a router must listen somewhere (e.g. [tcp/0.0.0.0:7447]); "
                             f"a session listens only on the endpoints its config gives")
        if cfg.acl and cfg.access_control:
            raise InputError(f"{path}: give 'acl' (roles) or 'access_control' (Zenoh's form), not both")
        if cfg.acl:
            from .access import access_control

            access_control(cfg.acl, cfg.prefix, str(path))  # checked here, with the file's name
        if cfg.mode not in ("peer", "client", "router"):
            raise InputError(f"{path}: field 'mode' must be peer, client or router, got {cfg.mode!r}")
        for k in ("listen", "connect"):
            v = getattr(cfg, k)
            if not isinstance(v, list) or not all(isinstance(e, str) for e in v):
                raise InputError(f"{path}: field '{k}' must be a list of endpoints like tcp/127.0.0.1:7447")
        for k in ("realtime_queue", "drop_wait_us", "lease_ms"):
            v = getattr(cfg, k)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v <= 0):
                raise InputError(f"{path}: field '{k}' must be a positive integer, got {v!r}")
        return cfg

    def zenoh_config(self):
        import zenoh

        c = zenoh.Config()
        c.insert_json5("mode", json.dumps(self.mode))
        c.insert_json5("scouting/multicast/enabled", json.dumps(bool(self.scouting)))
        # Only the listeners asked for: a Zenoh peer otherwise listens on every interface (tcp/[::]:0)
        # with none of the config's TLS or authentication, and learns other peers by gossip and links
        # to them directly, around the robot bridge's access control.
        c.insert_json5("listen/endpoints", json.dumps(self.listen))
        if not self.scouting:
            c.insert_json5("scouting/gossip/enabled", "false")
        if self.connect:
            c.insert_json5("connect/endpoints", json.dumps(self.connect))
            # Zenoh retries a refused connection after 1 s, then longer: a pipeline started beside
            # its robot bridge waited a whole second for the bridge's listener (here: 50 ms, then
            # growing to at most 250 ms; a refused connect on loopback costs nothing)
            c.insert_json5("connect/retry", json.dumps({"period_init_ms": 50, "period_max_ms": 250,
                                                        "period_increase_factor": 1.5}))
        if self.tls:
            c.insert_json5("transport/link/tls", json.dumps(self.tls))
        if self.auth:
            c.insert_json5("transport/auth/usrpwd", json.dumps(self.auth))
        if self.acl:
            from .access import access_control

            c.insert_json5("access_control", json.dumps(access_control(self.acl, self.prefix)))
        elif self.access_control:
            c.insert_json5("access_control", json.dumps(self.access_control))
        if self.lease_ms:
            c.insert_json5("transport/link/tx/lease", json.dumps(int(self.lease_ms)))
        c.insert_json5("transport/link/tx/queue/size/real_time", json.dumps(int(self.realtime_queue)))
        c.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop",
                       json.dumps(int(self.drop_wait_us)))
        return c

    def open(self):
        import zenoh

        return zenoh.open(self.zenoh_config())

    # key expressions
    def key(self, *parts: str) -> str:
        return "/".join([self.prefix, self.session, *parts])

    def command_key(self, hand: str) -> str:
        return self.key("robot", hand, "command")

    def status_key(self, hand: str) -> str:
        return self.key("robot", hand, "status")

    def info_key(self, hand: str) -> str:
        return self.key("robot", hand, "info")

    def alive_key(self, who: str) -> str:
        return self.key("alive", who)


def free_port() -> int:
    """A TCP port on loopback that is free now (for a private bridge endpoint or a test)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
