"""The helper processes' logins to the controller's own Zenoh session: per-run identities, never configured.

With perception in its own process (``perception.isolation: process``) the child dials the controller as a
Zenoh client, so the camera's frames reach it through the controller's Zenoh runtime. When the controller
authenticates its peers (usrpwd, docs/security.md) the child needs an identity the deployer's dictionary
does not have. :func:`internal_peer` makes one for this run: a random user and 128-bit password appended to
a private copy of the dictionary (directory 0700, files 0600, removed on :meth:`InternalPeer.close`), and an
ACL subject allowed exactly what perception does — subscribe to depth frames, publish the perception keys.
The controller's session is opened with those overrides; the deployer's files are never written.

The command gateway in its own process (``zenoh.gateway: process``, controller/service/gateway.py) gets a
second identity the same way, allowed exactly what the gateway does: declare the command subscriber and
queryables (``cmd/*``, ``status``), receive the puts and queries routed to them, reply, publish ``cmd/reply``.
"""

from __future__ import annotations

import json
import secrets
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.service.auth import _write_private

RULE_ID = "softarm-perception-process"
#: what each helper process may do on the controller's session: (messages, key expressions), both flows
ROLES: dict[str, tuple[list[str], list[str]]] = {
    "perception": (["put", "declare_subscriber"], ["softarm/*/camera/*/depth", "softarm/*/perception/**"]),
    "gateway": (["put", "declare_subscriber", "query", "declare_queryable", "reply"],
                ["softarm/*/cmd/*", "softarm/*/status"]),
}


@dataclass(frozen=True)
class InternalPeer:
    """``session_extra``: overrides for the controller's own session (``make_config(extra=...)``);
    ``child_config_files``: each helper role's Zenoh config (its login); empty when the controller authenticates
    nobody (the development switch)."""

    session_extra: dict[str, Any] = field(default_factory=dict)
    child_config_files: dict[str, str] = field(default_factory=dict)
    directory: Path | None = None

    @property
    def child_config_file(self) -> str | None:
        """The perception process's login (None: no credentials)."""
        return self.child_config_files.get("perception")

    def config_for(self, role: str) -> str | None:
        return self.child_config_files.get(role)

    def close(self) -> None:
        if self.directory is not None:
            shutil.rmtree(self.directory, ignore_errors=True)


class NoInternalLogin(RuntimeError):
    """The controller's Zenoh authentication is not one a per-run identity can join (mutual TLS)."""


def _json(zc: Any, key: str) -> Any:
    try:
        return json.loads(zc.get_json(key))
    except Exception:  # noqa: BLE001 - an absent key
        return None


def internal_peer(config_file: str, roles: tuple[str, ...] = ("perception",)) -> InternalPeer:
    """The identities for the helper processes (``roles``, keys of :data:`ROLES`) under the controller's
    ``zenoh.config_file`` (may be '')."""
    if not config_file or not roles:
        return InternalPeer()
    import zenoh

    zc = zenoh.Config.from_file(str(Path(config_file).expanduser()))
    usrpwd = _json(zc, "transport/auth/usrpwd") or {}
    dictionary = usrpwd.get("dictionary_file")
    if not dictionary:
        tls = _json(zc, "transport/link/tls") or {}
        if tls.get("enable_mtls"):
            raise NoInternalLogin("the controller authenticates peers by mutual TLS: no per-run login for "
                                  f"{', '.join(roles)}")
        return InternalPeer()  # nobody is authenticated: the children dial as anyone does
    directory = Path(tempfile.mkdtemp(prefix="softarm-internal-"))  # 0700
    users = {role: (f"softarm-{role}-{secrets.token_hex(4)}", secrets.token_hex(16)) for role in roles}
    files: dict[str, str] = {}
    try:
        text = Path(dictionary).expanduser().read_text(encoding="utf-8")
        merged = directory / "users.txt"
        lines = "".join(f"{u}:{pw}\n" for u, pw in users.values())
        _write_private(merged, text + ("" if text.endswith("\n") or not text else "\n") + lines)
        for role, (user, password) in users.items():
            child = directory / f"{role}.json5"
            _write_private(child, json.dumps({"transport": {"auth": {"usrpwd": {"user": user, "password": password}}}}))
            files[role] = str(child)
    except OSError:
        shutil.rmtree(directory, ignore_errors=True)
        raise
    extra: dict[str, Any] = {"transport/auth/usrpwd/dictionary_file": str(merged)}
    acl = _json(zc, "access_control") or {}
    if acl.get("enabled"):
        rules, subjects, policies = list(acl.get("rules", [])), list(acl.get("subjects", [])), \
            list(acl.get("policies", []))
        for role, (user, _) in users.items():
            rid = RULE_ID if role == "perception" else f"softarm-{role}-process"
            messages, key_exprs = ROLES[role]
            rules.append({"id": rid, "permission": "allow", "flows": ["ingress", "egress"], "messages": messages,
                          "key_exprs": key_exprs})
            subjects.append({"id": rid, "usernames": [user]})
            policies.append({"rules": [rid], "subjects": [rid]})
        extra.update({"access_control/rules": rules, "access_control/subjects": subjects,
                      "access_control/policies": policies})
    return InternalPeer(extra, files, directory)
