"""Manual check that the shipped TLS/mTLS Zenoh examples work (not collected by pytest: needs ``openssl``).

Makes a throw-away CA and certificates with the openssl CLI in a temporary directory, then opens real
loopback sessions with config/zenoh/controller-tls.json5 (+ the ACL of controller-acl.json5) and
controller-mtls.json5, the certificate paths overridden. Prints, per peer, (sessions, telemetry samples
received) and which commands reached the controller's cmd/* subscriber.

Run: /tmp/venv/bin/python tests/manual/check_tls_examples.py
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
Z = ROOT / "config" / "zenoh"


def make_pki(d: Path, names: list[str]) -> None:
    def sh(*a: str) -> None:
        subprocess.run(a, cwd=d, check=True, capture_output=True)

    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes")
    sh("openssl", "req", "-x509", *ec, "-days", "2", "-subj", "/CN=softarm-test-ca", "-keyout", "ca.key",
       "-out", "ca.crt")
    for n in names:
        sh("openssl", "req", *ec, "-subj", f"/CN={n}", "-keyout", f"{n}.key", "-out", f"{n}.csr")
        (d / f"{n}.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
                                    "extendedKeyUsage=serverAuth,clientAuth\n")
        sh("openssl", "x509", "-req", "-in", f"{n}.csr", "-CA", "ca.crt", "-CAkey", "ca.key", "-CAcreateserial",
           "-days", "2", "-extfile", f"{n}.ext", "-out", f"{n}.crt")


def run(ctl_cfg: str, ctl_extra: dict[str, Any], peers: dict[str, tuple[str, dict[str, Any]]]) -> None:
    from drivers.zenoh_session import free_tcp_port, open_session

    ep = f"tls/localhost:{free_tcp_port()}"
    svc = open_session(listen=[ep], connect=[], config_file=Z / ctl_cfg, extra=ctl_extra)
    got: list[bytes] = []
    keep = [svc.declare_subscriber("softarm/arm1/cmd/*", lambda s: got.append(s.payload.to_bytes()))]
    pub = svc.declare_publisher("softarm/arm1/telemetry/state")
    sessions: dict[str, tuple[Any, list[int]]] = {}
    for name, (cfg, extra) in peers.items():
        p = open_session(connect=[ep], config_file=Z / cfg, extra=extra)
        seen: list[int] = []
        keep.append(p.declare_subscriber("softarm/arm1/telemetry/**", lambda s, seen=seen: seen.append(1)))
        sessions[name] = (p, seen)
    time.sleep(1.5)
    for name, (p, _) in sessions.items():
        p.put("softarm/arm1/cmd/stop", name.encode())
    for _ in range(5):
        pub.put(b"{}")
        time.sleep(0.02)
    time.sleep(0.5)
    print(f"{ctl_cfg}: commands that reached the controller: {sorted(got)}")
    for name, (p, seen) in sessions.items():
        print(f"  {name:20s} sessions {len(list(p.info.peers_zid()))}, telemetry samples {len(seen)}")
        p.close()
    svc.close()


def main() -> None:
    import zenoh

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        make_pki(d, ["controller", "operator-console-1", "monitor-1"])
        (d / "users.txt").write_text("operator:opw\nviewer:vpw\n")
        tls = {"transport/link/tls/listen_private_key": str(d / "controller.key"),
               "transport/link/tls/listen_certificate": str(d / "controller.crt"),
               "transport/link/tls/root_ca_certificate": str(d / "ca.crt")}
        acl = json.loads(zenoh.Config.from_file(str(Z / "controller-acl.json5")).get_json("access_control"))

        def peer_tls(user: str, pw: str) -> tuple[str, dict[str, Any]]:
            return "peer-tls.json5", {"transport/link/tls/root_ca_certificate": str(d / "ca.crt"),
                                      "transport/auth/usrpwd/user": user, "transport/auth/usrpwd/password": pw}

        def peer_mtls(cn: str) -> tuple[str, dict[str, Any]]:
            return "peer-mtls.json5", {"transport/link/tls/root_ca_certificate": str(d / "ca.crt"),
                                       "transport/link/tls/connect_private_key": str(d / f"{cn}.key"),
                                       "transport/link/tls/connect_certificate": str(d / f"{cn}.crt")}

        run("controller-tls.json5",
            {**tls, "transport/auth/usrpwd/dictionary_file": str(d / "users.txt"), "access_control": acl},
            {"operator": peer_tls("operator", "opw"), "viewer": peer_tls("viewer", "vpw"),
             "viewer, wrong password": peer_tls("viewer", "nope")})
        run("controller-mtls.json5", tls,
            {"operator-console-1": peer_mtls("operator-console-1"), "monitor-1": peer_mtls("monitor-1"),
             "no client certificate": ("peer-tls.json5",
                                       {"transport/link/tls/root_ca_certificate": str(d / "ca.crt")})})


if __name__ == "__main__":
    main()
