"""The perception process's login to the controller's own Zenoh session: a per-run identity, never configured.

With perception in its own process (``perception.isolation: process``) the child dials the controller as a
Zenoh client, so the camera's frames reach it through the controller's Zenoh runtime. When the controller
authenticates its peers (usrpwd, docs/security.md) the child needs an identity the deployer's dictionary
does not have. :func:`internal_peer` makes one for this run: a random user and 128-bit password appended to
a private copy of the dictionary (directory 0700, files 0600, removed on :meth:`InternalPeer.close`), and an
ACL subject allowed exactly what perception does — subscribe to depth frames, publish the perception keys.
The controller's session is opened with those overrides; the deployer's files are never written.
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


@dataclass(frozen=True)
class InternalPeer:
    """``session_extra``: overrides for the controller's own session (``make_config(extra=...)``);
    ``child_config_file``: the child's Zenoh config (its login), or None when the controller authenticates
    nobody (the development switch)."""

    session_extra: dict[str, Any] = field(default_factory=dict)
    child_config_file: str | None = None
    directory: Path | None = None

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


def internal_peer(config_file: str) -> InternalPeer:
    """The identity for the perception process under the controller's ``zenoh.config_file`` (may be '')."""
    if not config_file:
        return InternalPeer()
    import zenoh

    zc = zenoh.Config.from_file(str(Path(config_file).expanduser()))
    usrpwd = _json(zc, "transport/auth/usrpwd") or {}
    dictionary = usrpwd.get("dictionary_file")
    if not dictionary:
        tls = _json(zc, "transport/link/tls") or {}
        if tls.get("enable_mtls"):
            raise NoInternalLogin("the controller authenticates peers by mutual TLS: perception runs as a thread")
        return InternalPeer()  # nobody is authenticated: the child dials as anyone does
    directory = Path(tempfile.mkdtemp(prefix="softarm-perception-"))  # 0700
    user, password = f"softarm-perception-{secrets.token_hex(4)}", secrets.token_hex(16)
    try:
        text = Path(dictionary).expanduser().read_text(encoding="utf-8")
        merged = directory / "users.txt"
        _write_private(merged, text + ("" if text.endswith("\n") or not text else "\n") + f"{user}:{password}\n")
        child = directory / "perception.json5"
        _write_private(child, json.dumps({"transport": {"auth": {"usrpwd": {"user": user, "password": password}}}}))
    except OSError:
        shutil.rmtree(directory, ignore_errors=True)
        raise
    extra: dict[str, Any] = {"transport/auth/usrpwd/dictionary_file": str(merged)}
    acl = _json(zc, "access_control") or {}
    if acl.get("enabled"):
        both = ["ingress", "egress"]
        extra["access_control/rules"] = [*acl.get("rules", []), {
            "id": RULE_ID, "permission": "allow", "flows": both, "messages": ["put", "declare_subscriber"],
            "key_exprs": ["softarm/*/camera/*/depth", "softarm/*/perception/**"]}]
        extra["access_control/subjects"] = [*acl.get("subjects", []), {"id": RULE_ID, "usernames": [user]}]
        extra["access_control/policies"] = [*acl.get("policies", []), {"rules": [RULE_ID], "subjects": [RULE_ID]}]
    return InternalPeer(extra, str(child), directory)

