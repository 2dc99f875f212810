"""Who may do what on a teleop bus: Zenoh's own access control, built from a short form.

A bus config's ``acl`` mapping names identities by role; an identity is a TLS client certificate's
common name (with mTLS) or a ``transport/auth/usrpwd`` user name (both are matched)::

    acl:
      pipelines: [pipeline]        # may command the robot (put on .../robot/*/command)
      robots: [robot]              # may publish robot status and answer info queries (not command)
      viewers: [operator]          # may watch (subscribe, query), never command

This becomes Zenoh's ``access_control`` configuration with ``default_permission: deny``: a session
whose identity has no role (or that is not authenticated at all) gets nothing through, and each role
gets only the message kinds on the key expressions it needs. Put it in the config of every Zenoh
instance that others connect to (the robot bridge's listening peer, or the router): each instance
filters what its connected peers send it (ingress) and what it sends them (egress).
"""
from __future__ import annotations

from tracker.errors import InputError

ROLES = ("pipelines", "robots", "viewers")

#: every message kind of Zenoh 1.x access control
ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply", "liveliness_token",
                "declare_liveliness_subscriber", "liveliness_query"]


def access_control(acl: dict, prefix: str, source: str = "bus config") -> dict:
    """Zenoh's ``access_control`` mapping for the roles in ``acl`` on keys under ``prefix``."""
    if not isinstance(acl, dict):
        raise InputError(f"{source}: field 'acl' must map roles ({', '.join(ROLES)}) to lists of identities")
    bad = sorted(set(acl) - set(ROLES))
    if bad:
        raise InputError(f"{source}: acl: unknown role(s) {bad} (known: {list(ROLES)})")
    for role, names in acl.items():
        if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
            raise InputError(f"{source}: acl.{role} must be a list of identity names (certificate CNs or users)")
    if not acl.get("pipelines"):
        raise InputError(f"{source}: acl.pipelines must name at least one identity: nobody could command the robot")
    p = prefix
    # ingress = what a connected peer of that role sends this instance; egress = what this instance sends it
    rules = [
        {"id": "pipeline-commands", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["put", "declare_subscriber"], "key_exprs": [f"{p}/*/robot/*/command"]},
        {"id": "pipeline-watch", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["declare_subscriber", "query", "declare_queryable", "reply", "put", "liveliness_token",
                      "declare_liveliness_subscriber", "liveliness_query"],
         "key_exprs": [f"{p}/*/robot/*/status", f"{p}/*/robot/*/info", f"{p}/*/alive/**"]},
        {"id": "no-status-but-the-robots", "permission": "deny", "flows": ["ingress"],
         "messages": ["put", "declare_queryable", "reply"], "key_exprs": [f"{p}/*/robot/*/status", f"{p}/*/robot/*/info"]},
        {"id": "no-robot-token-but-the-robots", "permission": "deny", "flows": ["ingress"],
         "messages": ["liveliness_token"], "key_exprs": [f"{p}/*/alive/robot/**"]},
        {"id": "robot-everything", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ALL_MESSAGES, "key_exprs": [f"{p}/**", "@ros2_lv/**", "*/**"]},
        {"id": "robot-no-commands", "permission": "deny", "flows": ["ingress"],  # one robot must not command another
         "messages": ["put", "delete"], "key_exprs": [f"{p}/*/robot/*/command"]},
        {"id": "viewer-watch", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["declare_subscriber", "query", "declare_queryable", "reply", "put",
                      "declare_liveliness_subscriber", "liveliness_query", "liveliness_token"],
         "key_exprs": [f"{p}/**", "@ros2_lv/**", "*/**"]},
        {"id": "viewer-no-commands", "permission": "deny", "flows": ["ingress"],
         "messages": ["put", "delete", "declare_queryable", "reply", "liveliness_token"], "key_exprs": ["**"]},
    ]
    subjects, policies = [], []
    for role, rule_ids in (("pipelines", ["pipeline-commands", "pipeline-watch", "no-status-but-the-robots",
                                          "no-robot-token-but-the-robots"]),
                           ("robots", ["robot-everything", "robot-no-commands"]),
                           ("viewers", ["viewer-watch", "viewer-no-commands"])):
        names = acl.get(role) or []
        if not names:
            continue
        # two subjects, so that either kind of identity matches (a subject's attributes must all match)
        subjects += [{"id": f"{role}-cert", "cert_common_names": list(names)},
                     {"id": f"{role}-user", "usernames": list(names)}]
        policies.append({"id": f"{role}-policy", "rules": rule_ids, "subjects": [f"{role}-cert", f"{role}-user"]})
    used = {r for pol in policies for r in pol["rules"]}
    return {"enabled": True, "default_permission": "deny", "rules": [r for r in rules if r["id"] in used],
            "subjects": subjects, "policies": policies}
