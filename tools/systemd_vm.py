"""Boot a throwaway VM whose PID 1 is systemd, with the project installed as the real service.

The way (docs/deployment.md, "The systemd VM"): a minimal Debian 12 root file system from Debian's own
packages (``debootstrap --variant=minbase``), this machine's ``linux-image-amd64`` modules copied in
(vcan.ko, can-raw.ko), and a venv made by ``scripts/install-service.sh`` in a chroot from a wheelhouse
(``pip wheel`` on the host: the guest has no network). That root is cached under
``$EXO_VM_CACHE`` (default ``~/.cache/exo-daemon/systemd-vm``), keyed by its package list: the Debian
packages, the kernel, the project's dependencies and this builder's version. Each run copies the cached
root, adds the current project as a wheel, and boots it with ``vng --systemd --root ROOT --rw
--disable-kvm``; a command runs as root once systemd is up, writing its results into the root (the
console arrives mangled), where the host reads them after the VM powered off.

Usage (developers): ``python -m tools.systemd_vm [--keep]`` runs tests/systemd's driver.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from .vm import VmError, find_kernel

BUILDER_VERSION = "1"  # bump when the way the root is built changes
SUITE = "bookworm"
ROOT_PACKAGES = ("systemd", "systemd-sysv", "dbus", "iproute2", "kmod", "python3", "python3-venv", "udev")
CACHE_ENV = "EXO_VM_CACHE"
MIRROR_ENV = "EXO_VM_MIRROR"
DEFAULT_MIRROR = "http://deb.debian.org/debian"
PREFIX = "/opt/exo-daemon"
WHEELHOUSE = "/opt/exo-wheelhouse"
SRC = "/root/exo-src"
RESULTS = "/exo-results"
WHEELS = "/root/exo-wheels"
VM_CONFIG = f"{SRC}/tests/systemd/vm-config.yaml"
# The guest CPU (docs/deployment.md, "The systemd VM"): vng's default under software emulation is
# QEMU's "max", which offers AVX and AVX2, and with them NumPy's argpartition died with SIGSEGV in the
# daemon after a few minutes under this machine's QEMU 7.2 (the same code runs natively without
# fault). Nehalem has everything up to SSE4.2 and POPCNT (NumPy's x86-64-v2 baseline), no AVX, so
# every library takes its SSE code paths. The vng option comes last: QEMU keeps the last -cpu.
QEMU_CPU = "Nehalem"


def install_args(wheel_name: str) -> list[str]:
    """scripts/install-service.sh as the VM runs it (offline, this build, the VM config, no can0 unit)."""
    return [
        "bash", f"{SRC}/scripts/install-service.sh", "--prefix", PREFIX, "--wheelhouse", WHEELHOUSE,
        "--source", f"{WHEELS}/{wheel_name}", "--config", VM_CONFIG, "--no-can-unit",
    ]  # fmt: skip


def log(msg: str) -> None:
    print(f"systemd-vm: {msg}", flush=True)


def cache_dir() -> Path:
    env = os.environ.get(CACHE_ENV)
    return Path(env) if env else Path.home() / ".cache" / "exo-daemon" / "systemd-vm"


def debian_mirror() -> str:
    """$EXO_VM_MIRROR, else the first Debian ``URIs:`` of this machine's apt sources, else deb.debian.org."""
    env = os.environ.get(MIRROR_ENV)
    if env:
        return env
    for path in sorted(Path("/etc/apt/sources.list.d").glob("*.sources")):
        for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith("URIs:") and "security" not in line:
                return line.split()[1]
    lst = Path("/etc/apt/sources.list")
    if lst.is_file():
        for line in lst.read_text(encoding="utf-8", errors="replace").splitlines():
            parts = line.split()
            if parts[:1] == ["deb"] and "security" not in line:
                return next(p for p in parts[1:] if p.startswith(("http", "file", "ftp")))
    return DEFAULT_MIRROR


def project_dependencies(repo: Path) -> list[str]:
    data = tomllib.loads((repo / "pyproject.toml").read_text(encoding="utf-8"))
    return sorted(data["project"]["dependencies"])


def root_key(repo: Path, kernel_version: str) -> str:
    """The cache key: what goes into the root (packages, kernel, Python dependencies, the builder)."""
    parts = {
        "builder": BUILDER_VERSION,
        "suite": SUITE,
        "packages": sorted(ROOT_PACKAGES),
        "kernel": kernel_version,
        "python": project_dependencies(repo),
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def _run(
    cmd: Sequence[str], *, log_to: Path, env: dict[str, str] | None = None, timeout: float = 1800
) -> None:
    with log_to.open("ab") as out:
        out.write(f"\n$ {shlex.join(cmd)}\n".encode())
        out.flush()
        rc = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, timeout=timeout).returncode
    if rc != 0:
        tail = log_to.read_text(encoding="utf-8", errors="replace")[-3000:]
        raise VmError(f"{shlex.join(cmd[:3])}... exited {rc}; log {log_to}:\n{tail}")


def _clean_env() -> dict[str, str]:
    """A chroot environment free of the host's pip settings (index, find-links, constraints)."""
    return {"PATH": "/usr/sbin:/usr/bin:/sbin:/bin", "HOME": "/root", "LANG": "C.UTF-8"}


def build_wheels(repo: Path, out: Path, *, deps: bool, log_to: Path) -> None:
    """The project's wheel (and, with ``deps``, every dependency's) into ``out``, on the host."""
    out.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "pip", "wheel", "-q", "-w", str(out), str(repo)]
    if not deps:
        cmd.insert(4, "--no-deps")
    # The host's pip resolves torch==2.13.0 (the project's pin) to the local CPU build (scripts/setup.sh).
    _run(cmd, log_to=log_to)


def copy_sources(repo: Path, dest: Path) -> None:
    """The files install-service.sh and the driver need (scripts/, systemd/, tests/systemd/)."""
    if dest.exists():
        shutil.rmtree(dest)
    for sub in ("scripts", "systemd", "tests/systemd"):
        shutil.copytree(repo / sub, dest / sub, ignore=shutil.ignore_patterns("__pycache__"))


class _Mounts:
    """/proc and /dev inside a chroot, unmounted on exit."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.done: list[Path] = []

    def __enter__(self) -> _Mounts:
        for what, args in (("proc", ["-t", "proc", "proc"]), ("dev", ["--bind", "/dev"])):
            target = self.root / what
            subprocess.run(["mount", *args, str(target)], check=True)
            self.done.append(target)
        return self

    def __exit__(self, *exc: object) -> None:
        for target in reversed(self.done):
            subprocess.run(["umount", "-l", str(target)], check=False)


def ensure_root(repo: Path, kernel: Path, *, rebuild: bool = False) -> tuple[Path, bool]:
    """The cached root for this package list (built if missing); (path, built now?)."""
    version = kernel.name.removeprefix("vmlinuz-")
    key = root_key(repo, version)
    base = cache_dir() / f"root-{key}"
    if (base / ".exo-complete").is_file() and not rebuild:
        return base, False
    if shutil.which("debootstrap") is None:
        raise VmError("debootstrap not found: apt-get install debootstrap (bash scripts/setup.sh as root)")
    cache_dir().mkdir(parents=True, exist_ok=True)
    for old in cache_dir().glob("root-*"):  # one cached root at a time (about 1.5 GB)
        shutil.rmtree(old, ignore_errors=True)
    work = cache_dir() / f"building-{key}"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    root, blog = work / "root", work / "build.log"
    t0 = time.monotonic()
    log(f"building the root file system (debootstrap {SUITE}, cache key {key}); log: {blog}")
    _run(
        [
            "debootstrap",
            "--variant=minbase",
            f"--include={','.join(ROOT_PACKAGES)}",
            SUITE,
            str(root),
            debian_mirror(),
        ],
        log_to=blog,
    )
    log(f"debootstrap done after {time.monotonic() - t0:.0f} s; copying the kernel's modules")
    modules = Path("/lib/modules") / version
    shutil.copytree(modules, root / "lib/modules" / version, symlinks=True)
    log("building the wheelhouse on the host (the guest has no network)")
    build_wheels(repo, root / WHEELHOUSE.lstrip("/"), deps=True, log_to=blog)
    copy_sources(repo, root / SRC.lstrip("/"))
    (root / "etc/hostname").write_text("exo-vm\n")
    (root / "etc/fstab").write_text("")
    log("installing the venv in a chroot with scripts/install-service.sh")
    wheel = next((root / WHEELHOUSE.lstrip("/")).glob("exo_daemon-*.whl"))
    with _Mounts(root):
        _run(
            [
                "chroot", str(root), "bash", f"{SRC}/scripts/install-service.sh", "--prefix", PREFIX,
                "--wheelhouse", WHEELHOUSE, "--source", f"{WHEELHOUSE}/{wheel.name}",
            ],
            log_to=blog,
            env=_clean_env(),
        )  # fmt: skip
    (root / ".exo-complete").write_text(f"built in {time.monotonic() - t0:.0f} s\n")
    shutil.move(blog, root / ".exo-build.log")
    root.rename(base)
    shutil.rmtree(work, ignore_errors=True)
    log(f"root file system ready after {time.monotonic() - t0:.0f} s: {base}")
    return base, True


@dataclass(frozen=True)
class SystemdVmRun:
    wall_time_s: float
    build_time_s: float
    boot_time_s: float
    timed_out: bool
    returncode: int | None
    results: dict[str, object]
    log: str
    console: str


def run_driver_in_vm(
    repo: Path,
    *,
    timeout_s: float = 1800.0,
    memory: str = "2G",
    cpus: int = 2,
    keep: bool = False,
    on_output: Callable[[str], None] | None = None,
) -> SystemdVmRun:
    """Build (or reuse) the root, copy it, boot systemd in it and run tests/systemd/vm_driver.py as root."""
    t0 = time.monotonic()
    kernel = find_kernel()
    vng = Path(sys.executable).parent / "vng"
    if not vng.is_file():
        raise VmError(f"{vng} not found: install virtme-ng into the venv (pip install -e '.[dev]')")
    base, _ = ensure_root(repo, kernel)
    build_s = time.monotonic() - t0
    run_dir = Path(tempfile.mkdtemp(prefix="run-", dir=cache_dir()))
    root = run_dir / "root"
    try:
        subprocess.run(["cp", "-a", "--reflink=auto", str(base), str(root)], check=True)
        wheels = root / WHEELS.lstrip("/")
        build_wheels(repo, wheels, deps=False, log_to=run_dir / "wheel.log")
        copy_sources(repo, root / SRC.lstrip("/"))
        wheel = next(wheels.glob("exo_daemon-*.whl"))
        args = install_args(wheel.name)
        (root / "root/exo-install-args").write_text("\n".join(args) + "\n")
        # The same install, first in a chroot at native speed (pip, check-config: minutes under
        # emulation); inside the VM it then finds this build and config in place and does the systemd
        # part (units, daemon-reload, verify, enable) against the running systemd.
        log("installing this build in a chroot (scripts/install-service.sh)")
        with _Mounts(root):
            _run(["chroot", str(root), *args], log_to=run_dir / "install.log", env=_clean_env())
        # VM-only fixtures (tests/systemd): a 0700 /var/lib/private once virtme-ng's init has mounted
        # its own 1777 tmpfs there (exo-vm-varlib.service, pulled in by the drop-in) and a longer start
        # timeout (emulated CPU). The unit is enabled, so systemd starts it at boot, before vcan0 exists.
        fixtures = repo / "tests/systemd"
        etc = root / "etc/systemd/system"
        shutil.copy(fixtures / "exo-vm-varlib.service", etc / "exo-vm-varlib.service")
        shutil.copy(fixtures / "zz-vm-emulation.conf", etc / "exo-daemon.service.d/zz-vm-emulation.conf")
        results = root / RESULTS.lstrip("/")
        results.mkdir()
        python = f"{PREFIX}/venv/bin/python"
        cmd = f"{python} {SRC}/tests/systemd/vm_driver.py > {RESULTS}/driver.log 2>&1; echo $? > {RESULTS}/rc"
        argv = [
            str(vng), "-r", str(kernel), "--root", str(root), "--rw", "--systemd", "--disable-kvm",
            "--memory", memory, "--cpus", str(cpus), f"--qemu-opts=-cpu {QEMU_CPU}", "--", cmd,
        ]  # fmt: skip
        env = {**os.environ, "PATH": f"{vng.parent}{os.pathsep}{os.environ.get('PATH', '')}"}
        log(f"booting systemd in the VM ({' '.join(argv[:8])} ...)")
        boot_t0 = time.monotonic()
        console = run_dir / "console.log"
        timed_out = False
        follow_offset = 0
        driver_log = results / "driver.log"
        with console.open("wb") as out:
            proc = subprocess.Popen(
                argv,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
            )
            rc: int | None = None
            while rc is None and not timed_out:
                try:
                    rc = proc.wait(timeout=2.0)
                except subprocess.TimeoutExpired:
                    timed_out = time.monotonic() - boot_t0 > timeout_s
                if on_output is not None and driver_log.is_file():
                    with driver_log.open("rb") as f:
                        f.seek(follow_offset)
                        chunk = f.read()
                    follow_offset += len(chunk)
                    if chunk:
                        on_output(chunk.decode("utf-8", errors="replace"))
            if timed_out:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        boot_s = time.monotonic() - boot_t0
        res_file = results / "results.json"
        try:
            data = json.loads(res_file.read_text(encoding="utf-8")) if res_file.is_file() else {}
        except ValueError as err:
            data = {"error": f"results.json unreadable: {err}"}
        rc_text = (results / "rc").read_text().strip() if (results / "rc").is_file() else ""
        data.setdefault("driver_rc", int(rc_text) if re.fullmatch(r"-?\d+", rc_text) else None)
        return SystemdVmRun(
            wall_time_s=time.monotonic() - t0,
            build_time_s=build_s,
            boot_time_s=boot_s,
            timed_out=timed_out,
            returncode=rc,
            results=data,
            log=driver_log.read_text(encoding="utf-8", errors="replace") if driver_log.is_file() else "",
            console=console.read_text(encoding="utf-8", errors="replace"),
        )
    finally:
        if keep:
            log(f"kept {run_dir}")
        else:
            shutil.rmtree(run_dir, ignore_errors=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--keep", action="store_true", help="keep the run's root file system")
    parser.add_argument("--build-only", action="store_true", help="only build (or check) the cached root")
    parser.add_argument("--timeout", type=float, default=1800.0)
    args = parser.parse_args(argv)
    repo = Path(__file__).resolve().parents[1]
    try:
        if args.build_only:
            path, built = ensure_root(repo, find_kernel())
            log(f"{'built' if built else 'cached'}: {path}")
            return 0
        run = run_driver_in_vm(
            repo, timeout_s=args.timeout, keep=args.keep, on_output=lambda s: print(s, end="")
        )
    except VmError as err:
        print(f"systemd-vm: {err}", file=sys.stderr)
        return 2
    print(json.dumps(run.results, indent=2))
    log(f"wall {run.wall_time_s:.0f} s (root {run.build_time_s:.0f} s, VM {run.boot_time_s:.0f} s)")
    if not run.results:
        print(run.console[-4000:])
    return 0 if run.results.get("ok") else 1


if __name__ == "__main__":
    sys.exit(main())
