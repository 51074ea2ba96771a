"""The unit files pass ``systemd-analyze verify`` and ``security --offline`` and keep CAN/Zenoh working.

verify needs ExecStart's binary to exist, so the units are copied to a temp dir with the venv path
replaced by this interpreter's absolute path (templating); the drop-in directory comes along.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNITS = Path(__file__).resolve().parents[2] / "systemd"
VENV_EXEC = "/opt/exo-daemon/venv/bin/exo-daemon"
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze not installed (apt: systemd)")


def _copy(tmp: Path, *, templated: bool = True, drop_in: bool = True) -> Path:
    dst = tmp / "units"
    shutil.copytree(UNITS, dst)
    if not drop_in:
        shutil.rmtree(dst / "exo-daemon.service.d")
    if templated:
        svc = dst / "exo-daemon.service"
        svc.write_text(svc.read_text().replace(VENV_EXEC, sys.executable))
    return dst


def _analyze(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    assert ANALYZE is not None
    return subprocess.run([ANALYZE, *args], cwd=cwd, capture_output=True, text=True, timeout=60)


def _settings(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        if "=" in line and not line.lstrip().startswith(("#", "[")):
            key, value = line.split("=", 1)
            out.setdefault(key.strip(), []).append(value.strip())
    return out


@needs_analyze
@pytest.mark.parametrize("drop_in", [False, True])
def test_units_verify_clean(tmp_path: Path, drop_in: bool) -> None:
    d = _copy(tmp_path, drop_in=drop_in)
    res = _analyze(d, "verify", "--man=no", "./exo-daemon.service", "./exo-can0.service")
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "" and res.stderr.strip() == ""  # no unknown keys, no warnings


@needs_analyze
def test_verify_really_checks_the_exec_path(tmp_path: Path) -> None:
    d = _copy(tmp_path, templated=False)
    res = _analyze(d, "verify", "--man=no", "./exo-daemon.service")
    assert res.returncode != 0 and VENV_EXEC in res.stderr


@needs_analyze
@pytest.mark.parametrize("unit", ["exo-daemon.service", "exo-can0.service"])
def test_security_exposure_is_low(tmp_path: Path, unit: str) -> None:
    d = _copy(tmp_path)
    res = _analyze(d, "security", "--offline=yes", "--no-pager", f"./{unit}")
    found = re.search(r"Overall exposure level for \S+: ([0-9.]+)", res.stdout + res.stderr)
    assert found, res.stdout + res.stderr
    assert float(found.group(1)) <= 2.5


def test_daemon_unit_contract() -> None:
    s = _settings((UNITS / "exo-daemon.service").read_text())
    assert s["Type"] == ["notify"] and s["Restart"] == ["on-failure"]
    assert s["WatchdogSec"] == ["2s"] and s["DynamicUser"] == ["yes"]
    assert s["StateDirectory"] == ["exo-daemon"] and s["ConfigurationDirectory"] == ["exo-daemon"]
    assert set(s["RestrictAddressFamilies"][0].split()) == {
        "AF_CAN",
        "AF_NETLINK",
        "AF_INET",
        "AF_INET6",
        "AF_UNIX",
    }
    assert "MemoryDenyWriteExecute" not in s  # breaks libffi callbacks (docs/method.md §8)
    assert s["ExecStart"][0].split()[1:] == ["run", "--config", "/etc/exo-daemon/config.yaml"]
    for key in ("NoNewPrivileges", "ProtectHome", "PrivateTmp"):
        assert s[key] == ["yes"], key
    assert s["ProtectSystem"] == ["strict"]


def test_can_unit_and_realtime_drop_in() -> None:
    can = _settings((UNITS / "exo-can0.service").read_text())
    assert can["Type"] == ["oneshot"] and can["RemainAfterExit"] == ["yes"]
    assert "/usr/sbin/ip link set can0 type can bitrate 1000000 restart-ms 100" in can["ExecStart"]
    assert "/usr/sbin/ip link set can0 up" in can["ExecStart"]
    rt = _settings((UNITS / "exo-daemon.service.d" / "realtime.conf").read_text())
    assert rt["CPUSchedulingPolicy"] == ["fifo"] and "LimitRTPRIO" in rt
    assert "OPTIONAL" in (UNITS / "exo-daemon.service.d" / "realtime.conf").read_text()
