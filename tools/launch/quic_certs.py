"""`swarm up --transport quic`: a throw-away CA and a certificate for the bridge's address,
and the two zenoh config files that use them (docs/network.md).

    bridge_file, client_file = quic_configs(folder, "127.0.0.1")

zenoh's QUIC link is TLS: the bridge listens with a certificate, every client checks it
against the CA. The run makes both with the `openssl` command (a 2-day RSA key pair, the
bridge's address in subjectAltName), in a folder `swarm up` removes when the run ends. The
files are zenoh JSON5 bases (`--zenoh-config`): the endpoints still come from `--listen` and
`--connect`.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

from swarm.tools.errors import UserError


def _openssl(folder: Path, *args: str) -> None:
    result = subprocess.run(
        ["openssl", *args], cwd=folder, capture_output=True, text=True, timeout=60
    )
    if result.returncode != 0:
        last = (result.stderr.strip().splitlines() or ["failed"])[-1]
        raise UserError(f"--transport quic: openssl {args[0]}: {last}")


def quic_configs(folder: Path, address: str) -> tuple[Path, Path]:
    """(the bridge's zenoh config, the clients'), with their certificates, in `folder`."""
    if shutil.which("openssl") is None:
        raise UserError("--transport quic: needs `openssl` to make the run's TLS certificates")
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "san.cnf").write_text(f"subjectAltName=IP:{address},DNS:localhost\n")
    _openssl(folder, "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key",
             "-out", "ca.pem", "-days", "2", "-subj", "/CN=swarm-run-ca")  # fmt: skip
    _openssl(folder, "req", "-newkey", "rsa:2048", "-nodes", "-keyout", "bridge.key",
             "-out", "bridge.csr", "-subj", "/CN=swarm-bridge")  # fmt: skip
    _openssl(folder, "x509", "-req", "-in", "bridge.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
             "-CAcreateserial", "-out", "bridge.pem", "-days", "2",
             "-extfile", "san.cnf")  # fmt: skip
    bridge = folder / "bridge.json5"
    bridge.write_text(
        json.dumps(
            {
                "transport": {
                    "link": {
                        "tls": {
                            "listen_certificate": str(folder / "bridge.pem"),
                            "listen_private_key": str(folder / "bridge.key"),
                        }
                    }
                }
            }
        )
    )
    client = folder / "client.json5"
    client.write_text(
        json.dumps(
            {"transport": {"link": {"tls": {"root_ca_certificate": str(folder / "ca.pem")}}}}
        )
    )
    return bridge, client
