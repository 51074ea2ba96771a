"""Run the ``vcan``-marked tests inside a throwaway virtme-ng VM that has real SocketCAN.

This machine's kernel is built without CAN (docs/method.md §10): ``AF_CAN`` fails and ``ip link add ... type
vcan`` fails. Debian's ``linux-image-amd64`` ships ``vcan.ko`` and ``can-raw.ko``; ``vng`` boots that
kernel on the host's own root filesystem (read-only) with the host's Python and venv, under software
emulation (``--disable-kvm``: a KVM guest hangs here). Inside, vcan0 is brought up and
``python -m pytest -m vcan <files>`` runs; its output, JUnit XML and exit code land in a writable
directory shared with the host (``--rwdir``), so the verdict never depends on parsing the VM console.

Usage (developers): ``python -m tools.vm [test files...]``.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

IN_VM_ENV = "EXO_IN_VCAN_VM"
"""Set to ``1`` inside the VM: tests/conftest.py then runs vcan tests directly and blocks torch."""
KERNEL_ENV = "EXO_VCAN_VM_KERNEL"
"""Optional path of the vmlinuz to boot (default: the newest /boot/vmlinuz-* that has vcan.ko)."""
TIMEOUT_ENV = "EXO_VCAN_VM_TIMEOUT_S"
"""Optional hard limit for one VM run, seconds (default 1500: the emulated CPU is slow, the VM must not be cut short)."""
DEFAULT_TIMEOUT_S = 1500.0
VCAN_MARK = re.compile(r"\bmark\.vcan\b")
APT_HINT = "install qemu-system-x86, busybox-static and linux-image-amd64 (bash scripts/setup.sh as root)"


class VmError(RuntimeError):
    """The VM could not be prepared (no kernel, no vng)."""


@dataclass(frozen=True)
class RunCounts:
    """Totals from one JUnit XML report."""

    tests: int = 0
    failures: int = 0
    errors: int = 0
    skipped: int = 0
    time_s: float = 0.0

    @property
    def passed(self) -> int:
        return self.tests - self.failures - self.errors - self.skipped


@dataclass(frozen=True)
class VmRunResult:
    """What one VM run produced; ``problems()`` turns it into a verdict."""

    wall_time_s: float
    timed_out: bool
    vm_returncode: int | None
    setup_log: str
    pytest_returncode: int | None
    counts: RunCounts | None
    pytest_output: str
    console_log: str

    def problems(self, *, ci: bool) -> list[str]:
        """Reasons this run is a failure; empty when it passed. In CI a skipped vcan test fails too."""
        found: list[str] = []
        if self.timed_out:
            found.append(f"VM run hit the hard timeout after {self.wall_time_s:.0f} s and was killed")
        if self.pytest_returncode is None:
            found.append(
                "inner pytest never finished (VM did not boot or vcan0 setup failed); setup log: "
                + (self.setup_log.strip() or "<empty>")
            )
            return found
        if self.pytest_returncode != 0:
            found.append(f"inner pytest exited with {self.pytest_returncode}")
        if self.counts is None:
            found.append("inner pytest wrote no readable JUnit report")
            return found
        if self.counts.failures or self.counts.errors:
            found.append(f"{self.counts.failures} vcan test(s) failed, {self.counts.errors} errored")
        if self.counts.tests - self.counts.skipped <= 0:
            found.append("zero vcan tests ran")
        if ci and self.counts.skipped:
            found.append(f"{self.counts.skipped} vcan test(s) skipped, which CI counts as a failure")
        return found

    def summary(self) -> str:
        """Short human summary: counts and the wall time of boot + tests."""
        c = self.counts
        inner = (
            f"{c.passed} passed, {c.failures} failed, {c.errors} errors, {c.skipped} skipped" if c else "?"
        )
        inner_time = f"{c.time_s:.1f} s" if c else "?"
        return (
            f"vcan VM: {inner}; VM wall time {self.wall_time_s:.1f} s "
            f"(boot + vcan0 setup + tests; inner pytest {inner_time})"
        )


def vcan0_usable() -> bool:
    """True inside the test VM, or when this kernel has AF_CAN and a vcan0 link that is up."""
    if os.environ.get(IN_VM_ENV) == "1":
        return True
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        flags = int(Path("/sys/class/net/vcan0/flags").read_text(), 16)
    except (AttributeError, OSError, ValueError):
        return False
    return bool(flags & 0x1)  # IFF_UP


def parse_junit(xml_text: str) -> RunCounts:
    """Sum the <testsuite> totals of a pytest JUnit XML report."""
    root = ET.fromstring(xml_text)
    suites = [root] if root.tag == "testsuite" else list(root.iter("testsuite"))
    if not suites:
        raise ValueError("JUnit report has no <testsuite>")

    def total(name: str) -> int:
        return sum(int(s.get(name, "0")) for s in suites)

    return RunCounts(
        tests=total("tests"),
        failures=total("failures"),
        errors=total("errors"),
        skipped=total("skipped"),
        time_s=sum(float(s.get("time", "0")) for s in suites),
    )


def find_vcan_test_files(tests_dir: Path, exclude: Iterable[Path] = ()) -> list[Path]:
    """Test files under ``tests_dir`` that mention the ``vcan`` marker (``pytest.mark.vcan``).

    Only these are handed to the inner pytest, so modules without vcan tests (which may import torch,
    about 60 s under emulation) are never imported inside the VM.
    """
    excluded = {p.resolve() for p in exclude}
    return sorted(
        p
        for p in tests_dir.rglob("test_*.py")
        if p.resolve() not in excluded and VCAN_MARK.search(p.read_text(encoding="utf-8", errors="replace"))
    )


def _kernel_version(vmlinuz: Path) -> str:
    return vmlinuz.name.removeprefix("vmlinuz-")


def _has_vcan_module(version: str, modules_dir: Path) -> bool:
    return any((modules_dir / version / "kernel/drivers/net/can").glob("vcan.ko*"))


def find_kernel(boot_dir: Path = Path("/boot"), modules_dir: Path = Path("/lib/modules")) -> Path:
    """The newest ``vmlinuz-*`` in ``boot_dir`` whose modules include vcan.ko (or $EXO_VCAN_VM_KERNEL)."""
    override = os.environ.get(KERNEL_ENV)
    if override:
        if not Path(override).is_file():
            raise VmError(f"{KERNEL_ENV}={override} is not a file")
        return Path(override)
    candidates = [p for p in boot_dir.glob("vmlinuz-*") if _has_vcan_module(_kernel_version(p), modules_dir)]
    if not candidates:
        raise VmError(f"no {boot_dir}/vmlinuz-* with vcan.ko under {modules_dir}: {APT_HINT}")

    def version_key(p: Path) -> list[int]:
        return [int(n) for n in re.findall(r"\d+", _kernel_version(p))]

    return max(candidates, key=version_key)


def inner_script(
    repo: Path, python: Path, files: Sequence[Path], share: Path, ci: bool, timeout_s: int
) -> str:
    """The shell script the VM runs: bring vcan0 up, then pytest -m vcan with results in ``share``."""
    q = shlex.quote
    rels = " ".join(q(str(f)) for f in files)
    return f"""set -u
exec 2>&1
cd {q(str(repo))} || exit 97
export {IN_VM_ENV}=1 PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
{"export CI=true" if ci else "unset CI"}
{{ modprobe vcan && modprobe can-raw && ip link add dev vcan0 type vcan && ip link set up vcan0 \\
  && ip -details link show vcan0; }} > {q(str(share / "setup.log"))} 2>&1 || exit 98
timeout -s KILL {timeout_s} {q(str(python))} -m pytest -m vcan -v -p no:cacheprovider --durations=5 \\
  --junitxml={q(str(share / "junit.xml"))} {rels} > {q(str(share / "pytest.log"))} 2>&1
echo $? > {q(str(share / "pytest.rc"))}
"""


def _read(path: Path) -> str:
    return path.read_text(encoding="utf-8", errors="replace") if path.is_file() else ""


class _Follower:
    """Hands the new text of a growing file to a callback (``tail -f``)."""

    def __init__(self, path: Path, callback: Callable[[str], None] | None) -> None:
        self.path, self.callback, self.offset = path, callback, 0

    def poll(self) -> None:
        if self.callback is None or not self.path.is_file():
            return
        with self.path.open("rb") as f:
            f.seek(self.offset)
            chunk = f.read()
        if chunk:
            self.offset += len(chunk)
            self.callback(chunk.decode("utf-8", errors="replace"))


def run_vcan_tests_in_vm(
    repo: Path,
    files: Sequence[Path],
    *,
    share: Path,
    ci: bool,
    timeout_s: float | None = None,
    memory: str = "2G",
    kernel: Path | None = None,
    on_output: Callable[[str], None] | None = None,
) -> VmRunResult:
    """Boot the VM once, run the vcan tests in ``files`` inside it; hard-kill it after ``timeout_s``.

    ``share`` must be an empty host directory: it is the VM's only writable window to the host.
    ``on_output`` receives the inner pytest output as it grows (live progress for CI logs).
    ``timeout_s`` defaults to $EXO_VCAN_VM_TIMEOUT_S or 1500 s.
    """
    if timeout_s is None:
        try:
            timeout_s = float(os.environ.get(TIMEOUT_ENV) or DEFAULT_TIMEOUT_S)
        except ValueError:
            raise VmError(f"{TIMEOUT_ENV} must be a number of seconds") from None
    if not files:
        raise VmError("no vcan test files given")
    vmlinuz = kernel or find_kernel()
    python = Path(sys.executable)
    vng = python.parent / "vng"
    if not vng.is_file():
        raise VmError(f"{vng} not found: install virtme-ng into the venv (pip install -e '.[dev]')")
    script = share / "inner.sh"
    inner_timeout = max(30, int(timeout_s) - 60)
    script.write_text(inner_script(repo, python, files, share, ci, inner_timeout), encoding="utf-8")
    cmd = [
        str(vng), "-r", str(vmlinuz), "--disable-kvm", "--memory", memory,
        "--rwdir", str(share), "--cwd", str(repo), "--", f"sh {shlex.quote(str(script))}",
    ]  # fmt: skip
    env = {**os.environ, "PATH": f"{python.parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    console = share / "console.log"
    start = time.monotonic()
    timed_out = False
    with console.open("wb") as out:
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
        follower = _Follower(share / "pytest.log", on_output)
        returncode: int | None = None
        while returncode is None and not timed_out:
            try:
                returncode = proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                timed_out = time.monotonic() - start > timeout_s
            follower.poll()
        if timed_out:
            os.killpg(proc.pid, signal.SIGKILL)  # vng and its qemu child share this new session
            proc.wait()
    wall = time.monotonic() - start
    rc_text = _read(share / "pytest.rc").strip()
    junit = _read(share / "junit.xml")
    try:
        counts = parse_junit(junit) if junit else None
    except (ET.ParseError, ValueError):
        counts = None
    return VmRunResult(
        wall_time_s=wall,
        timed_out=timed_out,
        vm_returncode=returncode,
        setup_log=_read(share / "setup.log"),
        pytest_returncode=int(rc_text) if rc_text.lstrip("-").isdigit() else None,
        counts=counts,
        pytest_output=_read(share / "pytest.log"),
        console_log=_read(console),
    )


def _print_live(text: str) -> None:
    print(text, end="", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: run vcan tests (default: every vcan-marked file under tests/) in the VM; exit 1 on failure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("files", nargs="*", type=Path, help="test files (default: all with pytest.mark.vcan)")
    parser.add_argument("--timeout", type=float, default=None, help="hard limit, seconds (default 1500)")
    args = parser.parse_args(argv)
    repo = Path(__file__).resolve().parents[1]
    files = [f.resolve() for f in args.files] or find_vcan_test_files(repo / "tests")
    ci = os.environ.get("CI", "").lower() == "true"
    with tempfile.TemporaryDirectory(prefix="exo-vcan-vm-") as tmp:
        try:
            result = run_vcan_tests_in_vm(
                repo, files, share=Path(tmp), ci=ci, timeout_s=args.timeout, on_output=_print_live
            )
        except VmError as error:
            print(f"vcan VM: {error}", file=sys.stderr)
            return 2
    if not result.pytest_output:
        print(result.console_log[-4000:])
    print(result.summary())
    problems = result.problems(ci=ci)
    for problem in problems:
        print(f"FAIL: {problem}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
