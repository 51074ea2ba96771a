"""The unit's hardening stays as tight as docs/security.md quotes: ``systemd-analyze security
--offline`` scores no worse than the quoted figures, and the settings docs/security.md lists stay."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
UNITS = ROOT / "systemd"
DOC = ROOT / "docs" / "security.md"
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze not installed (apt: systemd)")


def _quoted(row: str) -> float:
    """The bold figure of the docs table row that starts with ``row``."""
    m = re.search(rf"^\| {re.escape(row)}[^|]*\| \*\*([0-9.]+)\*\* \|$", DOC.read_text(), re.M)
    assert m, f"docs/security.md has no quoted score for {row!r}"
    return float(m.group(1))


def _score(tmp_path: Path, drop_in: bool) -> float:
    assert ANALYZE is not None
    d = tmp_path / "units"
    shutil.copytree(UNITS, d)
    if not drop_in:
        shutil.rmtree(d / "exo-daemon.service.d")
    svc = d / "exo-daemon.service"
    svc.write_text(svc.read_text().replace("/opt/exo-daemon/venv/bin/exo-daemon", sys.executable))
    res = subprocess.run(
        [ANALYZE, "security", "--offline=yes", "--no-pager", "./exo-daemon.service"],
        cwd=d,
        capture_output=True,
        text=True,
        timeout=60,
    )
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+)", res.stdout + res.stderr)
    assert m, res.stdout + res.stderr
    return float(m.group(1))


@needs_analyze
@pytest.mark.parametrize(("drop_in", "row"), [(False, "now, without"), (True, "now, with the")])
def test_exposure_is_no_worse_than_documented(tmp_path: Path, drop_in: bool, row: str) -> None:
    assert _score(tmp_path, drop_in) <= _quoted(row)


def test_hardening_settings_stay() -> None:
    lines = {ln.strip() for ln in (UNITS / "exo-daemon.service").read_text().splitlines()}
    for setting in (
        "PrivateUsers=yes",
        "IPAddressDeny=any",
        "DynamicUser=yes",
        "CapabilityBoundingSet=",
        "UMask=0077",
        "RestrictAddressFamilies=AF_CAN AF_NETLINK AF_INET AF_INET6 AF_UNIX",
    ):
        assert setting in lines, setting
    allow = next(ln for ln in lines if ln.startswith("IPAddressAllow="))
    assert "any" not in allow and "localhost" in allow.split("=", 1)[1].split()
