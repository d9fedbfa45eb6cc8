"""`swarm up --transport quic`: a throw-away CA and a certificate for the bridge's address,
and the two zenoh config files that use them (docs/network.md).

    bridge_file, client_file = quic_configs(folder, "127.0.0.1")

zenoh's QUIC link is TLS: the bridge listens with a certificate, every client checks it
against the CA. The run makes both with the `openssl` command (a 2-day RSA key pair, the
bridge's address in subjectAltName), in a folder `swarm up` removes when the run ends. The
files are zenoh JSON5 bases (`--zenoh-config`): the endpoints still come from `--listen` and
`--connect`.

With direct peer carriage across `--hosts-netns`, each agent host is a zenoh peer that
listens too (its mesh listener, tools/launch/netns_hosts.py), so it needs a certificate of
its own: `peer_tls(folder, name, address)` issues one from the same CA, for that host's
address, and returns the TLS section its mesh file carries (its certificate to listen
with, the CA to check the bridge and the other hosts with).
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


def _issue(folder: Path, name: str, address: str) -> None:
    """`<name>.pem` and `<name>.key`: a certificate for `address`, signed by the run's CA."""
    (folder / f"{name}-san.cnf").write_text(f"subjectAltName=IP:{address},DNS:localhost\n")
    _openssl(folder, "req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key",
             "-out", f"{name}.csr", "-subj", f"/CN=swarm-{name}")  # fmt: skip
    _openssl(folder, "x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
             "-CAcreateserial", "-out", f"{name}.pem", "-days", "2",
             "-extfile", f"{name}-san.cnf")  # fmt: skip


def quic_configs(folder: Path, address: str) -> tuple[Path, Path]:
    """(the bridge's zenoh config, the clients'), with their certificates, in `folder`."""
    if shutil.which("openssl") is None:
        raise UserError("--transport quic: needs `openssl` to make the run's TLS certificates")
    folder.mkdir(parents=True, exist_ok=True)
    _openssl(folder, "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key",
             "-out", "ca.pem", "-days", "2", "-subj", "/CN=swarm-run-ca")  # fmt: skip
    _issue(folder, "bridge", address)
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


def peer_tls(folder: Path, name: str, address: str) -> dict:
    """The TLS section of a listening peer's zenoh config (an agent host of the mesh): a
    certificate for `address` from the CA `quic_configs` made in `folder`, and that CA to
    check whoever it connects to."""
    _issue(folder, name, address)
    return {
        "listen_certificate": str(folder / f"{name}.pem"),
        "listen_private_key": str(folder / f"{name}.key"),
        "root_ca_certificate": str(folder / "ca.pem"),
    }
