"""A throwaway PKI made with the openssl CLI at test time (no keys in the repo): a CA, the daemon's
server certificate (SAN 127.0.0.1), the same CA's certificate for another host name (SAN
exo-other.example only), two good client certificates of that CA and a rogue one from another CA. Every file is 0600, as the config's permission checks want."""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

OPENSSL = shutil.which("openssl")


@dataclass(frozen=True)
class Identity:
    cn: str
    cert: Path
    key: Path


@dataclass(frozen=True)
class PKI:
    ca: Path
    rogue_ca: Path
    daemon: Identity
    labeler: Identity  # may publish labels and watch modes
    viewer: Identity  # may only watch modes
    stranger: Identity  # signed by the CA, named in no ACL list
    rogue: Identity  # signed by rogue_ca
    misnamed: Identity  # signed by the CA, but for another host (no 127.0.0.1 / localhost)


def _run(*args: str) -> None:
    assert OPENSSL is not None
    subprocess.run([OPENSSL, *args], check=True, capture_output=True, timeout=30)


def _ca(d: Path, name: str) -> Path:
    key, pem = d / f"{name}.key", d / f"{name}.pem"
    _run(
        *("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"),
        *("-keyout", str(key), "-out", str(pem), "-days", "2", "-subj", f"/CN={name}"),
        *("-addext", "basicConstraints=critical,CA:TRUE"),
        *("-addext", "keyUsage=critical,keyCertSign,cRLSign"),
    )
    return pem


def _leaf(d: Path, cn: str, ca: Path, san: str = "IP:127.0.0.1,DNS:localhost") -> Identity:
    key, csr, pem, ext = d / f"{cn}.key", d / f"{cn}.csr", d / f"{cn}.pem", d / f"{cn}.ext"
    _run(
        *("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"),
        *("-keyout", str(key), "-out", str(csr), "-subj", f"/CN={cn}"),
    )
    ext.write_text(
        f"subjectAltName={san}\nextendedKeyUsage=serverAuth,clientAuth\nbasicConstraints=CA:FALSE\n"
    )
    _run(
        *("x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca.with_suffix(".key"))),
        *("-CAcreateserial", "-out", str(pem), "-days", "2", "-extfile", str(ext)),
    )
    return Identity(cn, pem, key)


@pytest.fixture(scope="session")
def pki(tmp_path_factory: pytest.TempPathFactory) -> PKI:
    if OPENSSL is None:
        pytest.skip("openssl CLI not installed")
    d = tmp_path_factory.mktemp("pki")
    ca, rogue_ca = _ca(d, "exo-test-ca"), _ca(d, "rogue-ca")
    pki = PKI(
        ca,
        rogue_ca,
        _leaf(d, "exo-daemon", ca),
        _leaf(d, "manual-switch", ca),
        _leaf(d, "dashboard", ca),
        _leaf(d, "stranger", ca),
        _leaf(d, "rogue", rogue_ca),
        _leaf(d, "exo-daemon-elsewhere", ca, san="DNS:exo-other.example"),
    )
    for p in d.iterdir():
        p.chmod(0o600)
    return pki
