"""Secured deployments: one Zenoh configuration per identity, with credentials and access control.

``exograsp secure init DIR`` writes ``DIR/<identity>.json5`` for the five identities
(``teleop``, ``hand``, ``exo``, ``recorder``, ``monitor``) and ``DIR/users.txt``, the
credentials dictionary of the router. Each file is a complete Zenoh configuration that any
Zenoh client loads as it is (``zenoh.Config.from_file``).

Topology: the ``teleop`` node's session is the deployment's Zenoh **router**; it listens on
``--listen`` and authenticates every other identity by user name and password (Zenoh
``usrpwd``). The other four are Zenoh **clients**: they never listen, so nothing can connect
to them; they reach each other only through the router.

Why user/password and not mutual TLS: Zenoh's ``usrpwd`` authenticates the side that opens a
link to the side that accepts it, and the router accepts every link, so it knows the user
name of every peer and its access control matches ``usernames`` subjects. It needs no
certificates, no new dependency (the wheel has it; a TLS setup would need a CA and per-host
certificates generated and renewed) and works over plain TCP. What it does not do: encrypt
traffic (put a ``tls/`` listen endpoint and certificates in ``teleop.json5`` for untrusted
networks, see docs/deployment.md). Passwords are 32 random bytes; ``users.txt`` and the
identity files are written mode 0600.

Access control (``access_control``, default ``deny``) in the router, by user name:

- ``teleop`` (the router's own session) publishes the command topics; only it may.
- ``hand`` / ``exo`` may publish only their own state topics (``PUBLISHES``), and receive
  only their own command topic.
- ``recorder`` may publish only session events (operator keys); ``monitor`` nothing.
  Both receive every ``exograsp/**`` topic.
- an unknown peer fails authentication: it gets no link, so nothing at all.

Each client file also has its own access control (towards the router): it sends only what
its identity publishes and accepts only what it needs, so a misconfigured router does not
open the hardware either.
"""

from __future__ import annotations

import json
import os
import secrets
import sys
from pathlib import Path

from teleop.bus import topics

IDENTITIES = ("teleop", "hand", "exo", "recorder", "monitor")
CLIENTS = IDENTITIES[1:]
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
USERS_FILE = "users.txt"

#: Keys each identity may publish (put) on the bus.
#: (READY: every node's start-up report; CONTROL: the acknowledgement that starts the nodes,
#: which only teleop may give in a secured deployment.)
PUBLISHES: dict[str, tuple[str, ...]] = {
    "teleop": (topics.HAND_COMMANDS, topics.EXO_MOTOR_COMMANDS, topics.FEEDBACK, topics.RENDERING,
               topics.STATUS, topics.EVENTS, topics.CONTROL, topics.READY),
    "hand": (topics.HAND_JOINT_STATES, topics.HAND_CHANNEL_STATES, topics.OBJECT_POSE, topics.WRIST_POSE,
             topics.ENERGY_HAND, topics.READY),
    "exo": (topics.EXO_JOINT_STATES, topics.EXO_MOTOR_STATES, topics.PASSIVITY, topics.ENERGY_EXO, topics.EVENTS,
            topics.READY),
    "recorder": (topics.EVENTS, topics.READY),
    "monitor": (),
}
#: Keys each client identity receives (put delivered to it); recorder and monitor get all.
RECEIVES: dict[str, tuple[str, ...]] = {
    "hand": (topics.HAND_COMMANDS, topics.ENERGY_EXO, topics.CONTROL),
    "exo": (topics.EXO_MOTOR_COMMANDS, topics.ENERGY_HAND, topics.CONTROL),
    "recorder": ("exograsp/**",),
    "monitor": ("exograsp/**",),
}
COMMAND_KEYS = (topics.HAND_COMMANDS, topics.EXO_MOTOR_COMMANDS)
#: Zenoh link protocols a client's own ACL treats as "the link to the router".
_LINKS = ["tcp", "tls", "quic", "udp", "unixsock-stream", "ws"]


class SecureError(ValueError):
    """A secured deployment folder that cannot be written or used."""


def _rule(rule_id: str, flows: list[str], messages: list[str], keys) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": list(keys)}


def _subscribe_rule(rule_id: str) -> dict:
    """Subscriber declarations travel both ways on ``exograsp/**`` (they carry no data)."""
    return _rule(rule_id, ["ingress", "egress"], ["declare_subscriber"], ["exograsp/**"])


def router_acl() -> dict:
    """The router's ACL: per client identity, what it may put (ingress) and be sent (egress)."""
    rules, subjects, policies = [_subscribe_rule("subscribe")], [], []
    for who in CLIENTS:
        ids = ["subscribe"]
        if PUBLISHES[who]:
            rules.append(_rule(f"{who}_publishes", ["ingress"], ["put"], PUBLISHES[who]))
            ids.append(f"{who}_publishes")
        rules.append(_rule(f"{who}_receives", ["egress"], ["put"], RECEIVES[who]))
        ids.append(f"{who}_receives")
        subjects.append({"id": who, "usernames": [who]})
        policies.append({"id": who, "rules": ids, "subjects": [who]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def client_acl(who: str) -> dict:
    """A client's own ACL towards the router: it sends only ``PUBLISHES[who]``, accepts only
    ``RECEIVES[who]``."""
    rules = [_subscribe_rule("subscribe"), _rule("receives", ["ingress"], ["put"], RECEIVES[who])]
    if PUBLISHES[who]:
        rules.append(_rule("publishes", ["egress"], ["put"], PUBLISHES[who]))
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": [{"id": "router", "link_protocols": _LINKS}],
            "policies": [{"id": "router", "rules": [r["id"] for r in rules], "subjects": ["router"]}]}


def identity_config(who: str, password: str, listen: list[str], connect: list[str], users_file: Path) -> dict:
    """The whole Zenoh configuration of identity ``who`` (a JSON-compatible dict)."""
    common = {"scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
    if who == "teleop":
        return {"mode": "router", **common, "listen": {"endpoints": list(listen)},
                "connect": {"endpoints": []},
                "transport": {"auth": {"usrpwd": {"user": who, "password": password,
                                                  "dictionary_file": str(users_file)}}},
                "access_control": router_acl()}
    return {"mode": "client", **common, "connect": {"endpoints": list(connect)},
            "listen": {"endpoints": []},
            "transport": {"auth": {"usrpwd": {"user": who, "password": password}}},
            "access_control": client_acl(who)}


def _write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` mode 0600, whole or not at all (temporary file + rename)."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def init(directory: str | Path, listen: list[str] | None = None, connect: list[str] | None = None,
         force: bool = False) -> list[Path]:
    """Write the five identity files and ``users.txt`` into ``directory``; return their paths.

    ``listen``: the router's endpoints (default ``tcp/127.0.0.1:7447``); ``connect``: what
    the clients connect to (default: ``listen``; give it when the router listens on
    ``0.0.0.0``). Existing files are an error unless ``force``."""
    listen = list(listen or [DEFAULT_LISTEN])
    connect = list(connect or listen)
    for e in (*listen, *connect):
        if "/" not in e or ":" not in e:
            raise SecureError(f"Zenoh endpoint {e!r} needs protocol/host:port, e.g. {DEFAULT_LISTEN}")
    wild = [e for e in connect if "0.0.0.0" in e or "[::]" in e]
    if wild:
        raise SecureError(f"clients cannot connect to {wild[0]!r}; give --connect with the router's address")
    d = Path(directory).resolve()
    if d.exists() and not d.is_dir():
        raise SecureError(f"{d} exists and is not a folder")
    names = [f"{w}.json5" for w in IDENTITIES] + [USERS_FILE]
    existing = [n for n in names if (d / n).exists()]
    if existing and not force:
        raise SecureError(f"{d} already holds {', '.join(existing)}; use --force to replace them "
                          "(every identity then needs its new file)")
    try:
        d.mkdir(parents=True, exist_ok=True, mode=0o700)
        passwords = {w: secrets.token_urlsafe(32) for w in IDENTITIES}
        users = d / USERS_FILE
        _write_private(users, "".join(f"{w}:{passwords[w]}\n" for w in CLIENTS))
        paths = []
        for who in IDENTITIES:
            conf = identity_config(who, passwords[who], listen, connect, users)
            path = d / f"{who}.json5"
            header = f"// exograsp secured deployment: identity '{who}' (see docs/deployment.md)\n"
            _write_private(path, header + json.dumps(conf, indent=2) + "\n")
            paths.append(path)
    except OSError as exc:
        raise SecureError(f"cannot write the deployment into {d}: {exc.strerror or exc}") from None
    return [*paths, users]


def register(subparsers) -> None:
    p = subparsers.add_parser("secure", help="secured deployments: credentials and access control per identity")
    sub = p.add_subparsers(dest="secure_command", metavar="ACTION", required=True)
    q = sub.add_parser(
        "init", help="write DIR/{teleop,hand,exo,recorder,monitor}.json5 and DIR/users.txt",
        description="Write one Zenoh configuration per identity: the teleop node is the router "
        "(user/password authentication, access control: only teleop publishes the command topics, "
        "hand/exo only their states, recorder/monitor only subscribe); the others are clients. "
        "Then run every bus command with --secure DIR. See docs/deployment.md.")
    q.add_argument("dir", type=Path, metavar="DIR")
    q.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"router (teleop) endpoint, repeatable (default {DEFAULT_LISTEN})")
    q.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="the endpoint the clients connect to (default: --listen)")
    q.add_argument("--force", action="store_true", help="replace an existing deployment in DIR")
    q.set_defaults(func=_init)


def _init(args) -> int:

    try:
        paths = init(args.dir, args.listen, args.connect, force=args.force)
    except SecureError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    for path in paths:
        print(path)
    return 0
