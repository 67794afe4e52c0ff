"""Secure by default: the controller opens Zenoh only with authenticated peers and an access-control list.

:func:`require_secure` runs before the controller opens its session (``run_service``). The Zenoh config file
(``zenoh.config_file``) must authenticate every peer — user/password (``transport/auth/usrpwd`` with a
dictionary file) or mutual TLS — and enable ``access_control`` with ``default_permission: deny``; otherwise
the controller refuses to start with a message that says what to add. ``zenoh.allow_unauthenticated`` is the
development switch: logged as a warning on every start, and refused outright when the CAN bus is a real
interface (socketcan on anything but ``vcan*``), so it cannot reach a real arm.

:func:`make_credentials` writes a throw-away set of identities (random passwords, files mode 0600 in a
directory mode 0700) with the roles of docs/security.md — what ``softarm demo``, the loop benchmark and the
tests use, so they run the same authenticated path as a deployment. :func:`controller_acl` is the ACL of
``config/zenoh/controller-acl.json5`` (a test keeps the two identical).
"""

from __future__ import annotations

import json
import logging
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.config import Config, ConfigError

log = logging.getLogger(__name__)
ROLES = ("operator", "viewer", "camera")


def real_bus(cfg: Config) -> bool:
    """True for a bus that can reach real boards (socketcan on a non-vcan interface)."""
    return cfg.bus.interface == "socketcan" and not cfg.bus.channel.startswith("vcan")


@dataclass(frozen=True)
class ZenohSecurity:
    authenticated: str  # "usrpwd", "mtls" or "" (none)
    acl: bool  # access_control enabled with default_permission deny
    problem: str  # why it is not secure ('' when it is)


def inspect_zenoh_file(path: str) -> ZenohSecurity:
    """What ``path`` (a Zenoh JSON5 config) does about peer identity and authorisation."""
    import zenoh

    p = Path(path).expanduser()
    if not p.is_file():
        return ZenohSecurity("", False, f"zenoh.config_file {str(p)!r} does not exist")
    try:
        zc = zenoh.Config.from_file(str(p))
        auth = json.loads(zc.get_json("transport/auth/usrpwd"))
        tls = json.loads(zc.get_json("transport/link/tls"))
        acl = json.loads(zc.get_json("access_control"))
    except Exception as exc:  # noqa: BLE001 - zenoh's own parse error, as one line
        return ZenohSecurity("", False, f"zenoh.config_file {str(p)!r} cannot be read: {str(exc)[:200]}")
    how = "usrpwd" if auth.get("dictionary_file") else ("mtls" if tls.get("enable_mtls") else "")
    deny = bool(acl.get("enabled")) and acl.get("default_permission") == "deny"
    problem = ""
    if not how:
        problem = (f"zenoh.config_file {str(p)!r} authenticates no peer: set transport/auth/usrpwd/dictionary_file "
                   "(or mutual TLS)")
    elif not deny:
        problem = f"zenoh.config_file {str(p)!r} has no access_control with default_permission 'deny'"
    return ZenohSecurity(how, deny, problem)


def require_secure(cfg: Config) -> str:
    """Raise :class:`ConfigError` unless the controller's Zenoh session will authenticate and authorise its
    peers, or the development switch allows otherwise (then a loud warning). Returns what was found."""
    z = cfg.zenoh
    problem = inspect_zenoh_file(z.config_file).problem if z.config_file else (
        "zenoh.config_file is empty: peers would not be authenticated")
    if not problem:
        return "authenticated peers, access control on"
    if not z.allow_unauthenticated:
        raise ConfigError(f"refusing to open Zenoh: {problem}. Anyone who reaches the endpoints could command the "
                          "arm and inject depth frames. Give zenoh.config_file a config with usrpwd/mTLS and the "
                          "ACL (config/zenoh/controller-acl.json5, docs/security.md); for development only, set "
                          "zenoh.allow_unauthenticated: true")
    if real_bus(cfg):
        raise ConfigError(f"zenoh.allow_unauthenticated is refused on a real CAN bus ({cfg.bus.interface} "
                          f"'{cfg.bus.channel}'): {problem}")
    for line in ("*" * 78, "UNAUTHENTICATED ZENOH (zenoh.allow_unauthenticated: true, development only):",
                 f"  {problem};", "  any peer reaching the endpoints may command the arm and inject depth frames",
                 "*" * 78):
        log.warning("%s", line)
    return f"UNAUTHENTICATED ({problem})"


def controller_acl() -> dict[str, Any]:
    """The access-control block of config/zenoh/controller-acl.json5 (roles of docs/security.md)."""
    both = ["ingress", "egress"]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {"id": "telemetry", "permission": "allow", "flows": both, "messages": ["put", "declare_subscriber"],
             "key_exprs": ["softarm/*/telemetry/**", "softarm/*/cmd/reply", "softarm/*/perception/occupancy"]},
            {"id": "status", "permission": "allow", "flows": both,
             "messages": ["query", "declare_queryable", "reply"], "key_exprs": ["softarm/*/status"]},
            {"id": "alive", "permission": "allow", "flows": both,
             "messages": ["liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
             "key_exprs": ["softarm/*/alive"]},
            {"id": "commands", "permission": "allow", "flows": both,
             "messages": ["put", "declare_subscriber", "query", "declare_queryable", "reply"],
             "key_exprs": ["softarm/*/cmd/*"]},
            {"id": "depth", "permission": "allow", "flows": both, "messages": ["put", "declare_subscriber"],
             "key_exprs": ["softarm/*/camera/*/depth"]},
        ],
        "subjects": [
            {"id": "everyone", "usernames": list(ROLES)},
            {"id": "operators", "usernames": ["operator"]},
            {"id": "cameras", "usernames": ["camera"]},
        ],
        "policies": [
            {"rules": ["telemetry", "status", "alive"], "subjects": ["everyone"]},
            {"rules": ["commands"], "subjects": ["operators"]},
            {"rules": ["depth"], "subjects": ["cameras"]},
        ],
    }


@dataclass(frozen=True)
class Credentials:
    directory: Path
    dictionary_file: Path  # "user:password" lines, for every listening side
    controller_file: Path  # Zenoh config of the controller: usrpwd dictionary + the ACL
    listener_file: Path  # Zenoh config of another listening side (e.g. a simulator): usrpwd dictionary, no ACL
    peer_files: dict[str, Path]  # role -> Zenoh config of a peer logging in as that role


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)


def make_credentials(directory: Path, roles: tuple[str, ...] = ROLES) -> Credentials:
    """Fresh identities for one run: a random 128-bit password per role (files 0600 in ``directory``, 0700)."""
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    pw = {r: secrets.token_hex(16) for r in roles}
    dic = directory / "zenoh-users.txt"
    _write_private(dic, "".join(f"{r}:{p}\n" for r, p in pw.items()))
    auth = {"usrpwd": {"dictionary_file": str(dic)}}
    ctl = directory / "controller.json5"
    _write_private(ctl, json.dumps({"transport": {"auth": auth}, "access_control": controller_acl()}, indent=1))
    lis = directory / "listener.json5"
    _write_private(lis, json.dumps({"transport": {"auth": auth}}, indent=1))
    peers = {}
    for r, p in pw.items():
        peers[r] = directory / f"peer-{r}.json5"
        _write_private(peers[r], json.dumps({"transport": {"auth": {"usrpwd": {"user": r, "password": p}}}}))
    return Credentials(directory, dic, ctl, lis, peers)
