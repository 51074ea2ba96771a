"""Runs inside the systemd VM as root (tools.systemd_vm): the service for real.

Steps, each recorded in /exo-results/results.json (the host test asserts on it):
1. ``scripts/install-service.sh`` (offline, from the wheelhouse) with a VM config: socketcan on vcan0,
   a light learner (the CPU is emulated), checkpoints every few seconds.
2. Start ``exo-daemon.service`` *before* vcan0 exists: it must stay ``activating`` with a
   ``STATUS=waiting for the CAN bus ...``; then vcan0 is created and it must become ``active`` (READY=1).
3. ``firmware-sim run`` on vcan0 feeds it; a Zenoh subscriber here receives mode and status samples.
4. Learn until a checkpoint holds learner updates; ``SIGSTOP`` the daemon: systemd's watchdog kills it
   and restarts it (``NRestarts`` grows); the restarted daemon restores its checkpoint.
5. ``ip link set vcan0 down`` then ``up``: the status shows CAN_BUS_OFF, then recovery.
6. Error frames injected on vcan0 through a raw socket (CAN_ERR_BUSOFF, CAN_ERR_CRTL passive,
   CAN_ERR_RESTARTED): the status shows bus_off / passive, then clears.
7. ``systemd-analyze security exo-daemon.service``: the exposure score.
Never imports torch (about a minute under emulation) nor exo_daemon beyond the protocol decoder.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import struct
import subprocess
import threading
import time
import traceback
from pathlib import Path
from typing import Any

import zenoh

RESULTS = Path("/exo-results")
SRC = Path("/root/exo-src")
VENV = Path("/opt/exo-daemon/venv")
UNIT = "exo-daemon.service"
BUS_OFF_FRAME = "CAN_BUS_OFF: bus state 'bus_off'"  # the fault detail of a CAN_ERR_BUSOFF error frame
T0 = time.monotonic()
results: dict[str, Any] = {"steps": {}, "ok": False}


def say(msg: str) -> None:
    print(f"[{time.monotonic() - T0:7.1f} s] {msg}", flush=True)


def sh(cmd: str, check: bool = True, timeout: float = 900, quiet: bool = False) -> str:
    if not quiet:
        say(f"$ {cmd[:160]}")
    p = subprocess.run(cmd, shell=True, capture_output=True, text=True, timeout=timeout)
    if check and p.returncode != 0:
        raise RuntimeError(f"{cmd!r} exited {p.returncode}: {p.stdout[-2000:]}{p.stderr[-2000:]}")
    return p.stdout + p.stderr


def show(*props: str) -> dict[str, str]:
    out = sh(f"systemctl show {UNIT} -p {','.join(props)}", quiet=True)
    return dict(line.split("=", 1) for line in out.splitlines() if "=" in line)


def wait_for(what: str, pred: Any, timeout: float, every: float = 1.0) -> Any:
    start = time.monotonic()
    end, note = start + timeout, start + 30
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        if show("ActiveState")["ActiveState"] == "failed":
            raise RuntimeError(
                f"{UNIT} failed while waiting for {what}: {show('Result', 'ExecMainCode', 'ExecMainStatus', 'NRestarts')}"
            )
        if time.monotonic() > note:  # progress in the log while waiting (emulation is slow)
            note += 30
            state = show("ActiveState", "SubState", "NRestarts", "StatusText")
            say(f"still waiting for {what} ({time.monotonic() - start:.0f} s): {state}")
            tail = sh(f"journalctl -u {UNIT} --no-pager -o short-monotonic -n 4", check=False, quiet=True)
            say("journal: " + " | ".join(tail.strip().splitlines()[-4:])[:600])
        time.sleep(every)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")


def inject_until(what: str, send: Any, pred: Any, timeout: float, resend_s: float = 5.0) -> tuple[Any, int]:
    """``send()`` an error frame, then again every ``resend_s`` until ``pred()`` holds (a frame the daemon's
    socket missed, e.g. while it reopened after the link came back, would otherwise stall the step);
    the value and how many frames it took."""
    sent, last = 0, -math.inf

    def seen() -> Any:
        nonlocal sent, last
        if time.monotonic() - last >= resend_s:
            send()
            sent, last = sent + 1, time.monotonic()
        return pred()

    return wait_for(what, seen, timeout), sent


def step(name: str, **data: Any) -> None:
    data["t_s"] = round(time.monotonic() - T0, 1)
    results["steps"][name] = data
    say(f"{name}: {json.dumps(data)[:400]}")
    save()


def save() -> None:
    (RESULTS / "results.json").write_text(json.dumps(results, indent=2) + "\n")


class Listener:
    """Zenoh subscriber on the daemon's mode and status keys (the VM's own loopback)."""

    def __init__(self) -> None:
        from exo_daemon.zenoh_link.protocol import decode_mode  # pure: no torch

        self.decode_mode = decode_mode
        self.lock = threading.Lock()
        self.modes: list[tuple[float, int, int]] = []  # (t, terrain, flags)
        self.mode_encodings: set[str] = set()
        self.refused = 0  # samples of another encoding (or undecodable)
        self.statuses: list[tuple[float, dict[str, Any]]] = []
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", '["tcp/127.0.0.1:7447"]')
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.subs = [
            self.session.declare_subscriber("exo/terrain/mode", self._mode),
            self.session.declare_subscriber("exo/status", self._status),
        ]

    def _mode(self, sample: zenoh.Sample) -> None:
        enc = str(sample.encoding)
        with self.lock:
            self.mode_encodings.add(enc)
        if enc != "application/octet-stream;exo.mode.v1":  # docs/protocol.md: refuse another encoding
            self.refused += 1
            return
        try:
            m = self.decode_mode(sample.payload.to_bytes())
        except Exception:
            self.refused += 1
            return
        with self.lock:
            self.modes.append((time.monotonic(), m.terrain, m.flags))

    def _status(self, sample: zenoh.Sample) -> None:
        if str(sample.encoding) != "application/json":
            self.refused += 1
            return
        try:
            doc = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with self.lock:
            self.statuses.append((time.monotonic(), doc))

    def latest(self) -> dict[str, Any] | None:
        with self.lock:
            return self.statuses[-1][1] if self.statuses else None

    def statuses_since(self, t: float) -> list[dict[str, Any]]:
        with self.lock:
            return [d for ts, d in self.statuses if ts >= t]

    def modes_since(self, t: float) -> list[tuple[float, int, int]]:
        with self.lock:
            return [m for m in self.modes if m[0] >= t]


def error_frame_socket() -> socket.socket:
    s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    s.bind(("vcan0",))
    return s


def send_error_frame(s: socket.socket, cls: int, crtl: int = 0) -> None:
    data = bytes([0, crtl, 0, 0, 0, 0, 0, 0])
    s.send(struct.pack("=IB3x8s", 0x20000000 | cls, 8, data))  # CAN_ERR_FLAG | class


def can_receivers() -> str:
    """Diagnostics: the kernel's error-frame receivers on vcan0 (each with its ``matches``) and CAN stats."""
    return sh("cat /proc/net/can/rcvlist_err /proc/net/can/stats", check=False, quiet=True)


def varlib() -> str:
    """Diagnostics: what PID 1 sees at /var/lib/private (mounts, mode)."""
    return sh(
        "stat -c '%a %U %n' /var/lib/private /var/lib/private/* 2>&1; "
        "grep -E 'var/lib| / ' /proc/1/mountinfo; findmnt -R /var/lib -o TARGET,FSTYPE,PROPAGATION,OPTIONS",
        check=False,
        quiet=True,
    )


def main() -> None:
    RESULTS.mkdir(exist_ok=True)
    # virtme-ng's init, which runs this driver, has made its mounts: exo-vm-varlib.service may now fix
    # /var/lib/private, and the boot-time start of the unit, ordered after it, proceeds
    Path("/run/exo-vm-ready").touch()
    # 1. install: the same command the host ran in a chroot (tools/systemd_vm.py), now
    # against the running systemd (daemon-reload, verify, enable)
    args = Path("/root/exo-install-args").read_text().split("\n")
    cfg = Path(args[args.index("--config") + 1])
    t = time.monotonic()
    p = subprocess.run([a for a in args if a], capture_output=True, text=True, timeout=1800)
    out = p.stdout + p.stderr
    (RESULTS / "install.log").write_text(out)
    if p.returncode != 0:
        raise RuntimeError(f"install-service.sh exited {p.returncode}: {out[-3000:]}")
    dropin = Path(f"/etc/systemd/system/{UNIT}.d/zz-vm-emulation.conf")
    assert dropin.is_file(), "the VM fixtures (tests/systemd/zz-vm-emulation.conf) are missing"
    step("install", seconds=round(time.monotonic() - t, 1), output=out.strip().splitlines()[-6:])
    enabled = sh(f"systemctl is-enabled {UNIT}", check=False).strip()
    step("enabled", is_enabled=enabled)

    # 2. start before vcan0 exists: it must wait (activating, STATUS=waiting ...), not fail or READY
    sh("modprobe vcan && modprobe can-raw")
    t = time.monotonic()
    sh(f"systemctl start --no-block {UNIT}")
    waiting = wait_for(
        "STATUS=waiting for the CAN bus",
        lambda: (
            (s := show("ActiveState", "SubState", "StatusText"))["StatusText"].startswith(
                "waiting for the CAN bus"
            )
            and s
        ),
        timeout=600,
    )
    step("waiting_for_bus", seconds=round(time.monotonic() - t, 1), **waiting)
    time.sleep(3)
    still = show("ActiveState", "SubState", "NRestarts", "StatusText")
    step("still_waiting", **still)
    sh("ip link add dev vcan0 type vcan && ip link set up vcan0")
    active = wait_for(
        "active",
        lambda: (
            (s := show("ActiveState", "SubState", "StatusText", "NRestarts", "MainPID"))["ActiveState"]
            == "active"
            and s
        ),
        timeout=60,
        every=0.5,
    )
    step("active_after_ready", seconds_since_start=round(time.monotonic() - t, 1), **active)
    results["varlib_after_ready"] = varlib()

    # 3. the nodes feed it; a subscriber receives modes and status
    listener = Listener()
    sim = subprocess.Popen(
        [str(VENV / "bin/firmware-sim"), "run", "--interface", "socketcan", "--channel", "vcan0",
         "--config", str(cfg), "--labels", "always"],
        stdout=(RESULTS / "firmware-sim.log").open("w"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    t_feed = time.monotonic()
    wait_for("mode samples", lambda: len(listener.modes_since(t_feed)) >= 30, timeout=120)
    time.sleep(5)
    modes = listener.modes_since(t_feed)
    span = modes[-1][0] - modes[0][0]
    st = listener.latest() or {}
    step(
        "fed",
        mode_samples=len(modes),
        mode_rate_hz=round((len(modes) - 1) / span, 1) if span > 0 else None,
        terrains=sorted({m[1] for m in modes}),
        mode_encodings=sorted(listener.mode_encodings),
        refused_samples=listener.refused,
        frames_seen=st.get("ticks"),
        faults=st.get("faults"),
        learning=st.get("learning"),
    )

    # 4. learn until a checkpoint holds updates, then SIGSTOP: the watchdog must restart it
    def checkpointed() -> dict[str, Any] | None:
        s = listener.latest()
        if s and s["checkpoint"]["saved"] >= 1 and s["learning"]["updates"] >= 20:
            return s
        return None

    before = wait_for("a checkpoint with learner updates", checkpointed, timeout=300)
    time.sleep(6)  # one more checkpoint interval, so the saved one holds at least those updates
    updates_before = (listener.latest() or before)["learning"]["updates"]
    pre = show("NRestarts", "ActiveState", "MainPID")
    step("before_sigstop", learner_updates=updates_before, saved=before["checkpoint"]["saved"], **pre)
    t = time.monotonic()
    os.kill(int(pre["MainPID"]), signal.SIGSTOP)
    # The feed waits while the daemon restarts: its imports take minutes on the emulated CPU, and the
    # simulator's frames would only compete with them for it.
    sim.send_signal(signal.SIGSTOP)
    wait_for(
        "NRestarts to grow",
        lambda: int(show("NRestarts")["NRestarts"]) > int(pre["NRestarts"]),
        timeout=120,
        every=0.5,
    )
    killed_after = round(time.monotonic() - t, 1)
    results["varlib_after_kill"] = varlib()
    after = wait_for(
        "active again",
        lambda: (
            (s := show("NRestarts", "ActiveState", "SubState", "MainPID", "Result"))["ActiveState"]
            == "active"
            and s
        ),
        timeout=600,
    )
    sim.send_signal(signal.SIGCONT)
    t_restart = time.monotonic()
    resumed = wait_for(
        "status of the restarted daemon",
        lambda: (s := listener.statuses_since(t_restart)) and s[-1],
        timeout=60,
    )
    journal = sh(
        f"journalctl -u {UNIT} --no-pager -o cat | grep -i -E 'watchdog|restor|checkpoint' | tail -n 12",
        check=False,
    )
    step(
        "watchdog_restart",
        killed_after_s=killed_after,
        systemctl_show=sh(f"systemctl show {UNIT} -p NRestarts,ActiveState").strip().splitlines(),
        main_pid_before=pre["MainPID"],
        main_pid_after=after["MainPID"],
        restore=resumed["checkpoint"]["restore"],
        restore_reasons=resumed["checkpoint"]["reasons"],
        learner_updates_after=resumed["learning"]["updates"],
        learner_updates_before=updates_before,
        journal=journal.strip().splitlines(),
    )

    # 5. link down, then up: a bus fault, then recovery, in the published status
    time.sleep(3)
    t = time.monotonic()
    sh("ip link set vcan0 down")
    down = wait_for(
        "CAN_BUS_OFF while vcan0 is down",
        lambda: next((d for d in listener.statuses_since(t) if "CAN_BUS_OFF" in d["faults"]), None),
        timeout=30,
    )
    time.sleep(2)
    t_up = time.monotonic()
    sh("ip link set vcan0 up")
    up = wait_for(
        "recovery after vcan0 up",
        lambda: next(
            (d for d in listener.statuses_since(t_up + 1.5) if "CAN_BUS_OFF" not in d["faults"]), None
        ),
        timeout=60,
    )
    step(
        "link_down_up",
        down_faults=down["faults"],
        down_details=[x for x in down["fault_details"] if "CAN" in x][:3],
        recovered_faults=up["faults"],
        recovered_in_s=round(time.monotonic() - t_up, 1),
    )

    # 6. error frames injected on vcan0 (CAN_ERR_BUSOFF, then CAN_ERR_RESTARTED; CRTL passive). The feed
    # waits meanwhile: on the emulated CPU the daemon's receive thread falls behind the simulator's
    # ~500 frames/s, and the restarted daemon's first ticks take seconds: an error frame the kernel did
    # hand to the daemon's socket (/proc/net/can/rcvlist_err counts them) has shown up in its status
    # only after two more were sent, 10 s later. So each is resent every 5 s, for up to 90 s.
    sim.send_signal(signal.SIGSTOP)
    time.sleep(2)
    results["can_receivers_before_error_frames"] = can_receivers()
    es = error_frame_socket()
    t = time.monotonic()
    off, n_off = inject_until(
        "CAN_BUS_OFF from an error frame",
        lambda: send_error_frame(es, 0x40),  # CAN_ERR_BUSOFF
        # the error frame's bus-off, not a link problem's "down"
        lambda: next((d for d in listener.statuses_since(t) if BUS_OFF_FRAME in d["fault_details"]), None),
        timeout=90,
    )
    time.sleep(1.5)
    t = time.monotonic()
    restarted, n_restarted = inject_until(
        "recovery after CAN_ERR_RESTARTED",
        lambda: send_error_frame(es, 0x100),  # CAN_ERR_RESTARTED
        lambda: next((d for d in listener.statuses_since(t + 1.5) if "CAN_BUS_OFF" not in d["faults"]), None),
        timeout=90,
    )
    t = time.monotonic()
    passive, n_passive = inject_until(
        "error-passive from an error frame",
        lambda: send_error_frame(es, 0x04, 0x20),  # CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE
        lambda: next(
            (d for d in listener.statuses_since(t) if any("error-passive" in x for x in d["fault_details"])),
            None,
        ),
        timeout=90,
    )
    send_error_frame(es, 0x04, 0x40)  # CAN_ERR_CRTL_ACTIVE: back to error-active
    es.close()
    results["can_receivers_after_error_frames"] = can_receivers()
    sim.send_signal(signal.SIGCONT)
    step(
        "error_frames_on_vcan0",
        busoff_faults=off["faults"],
        busoff_details=[x for x in off["fault_details"] if "CAN" in x][:3],
        after_restarted_faults=restarted["faults"],
        passive_details=[x for x in passive["fault_details"] if "CAN" in x][:3],
        frames_sent={"busoff": n_off, "restarted": n_restarted, "passive": n_passive},
    )

    # 7. the hardening score, online, as systemd itself computes it
    sec = sh(f"systemd-analyze security {UNIT} --no-pager", check=False)
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+) (\S+)", sec)
    step(
        "security",
        score=float(m.group(1)) if m else None,
        verdict=m.group(2) if m else None,
        tail=sec.strip().splitlines()[-1:],
    )

    sim.terminate()
    sim.wait(timeout=30)
    final = show("NRestarts", "ActiveState", "SubState")
    modes = listener.modes_since(0)
    names = ["even_ground", "uneven_ground", "stairs_up", "stairs_down", "ramp_up", "ramp_down", "turn"]
    counts: dict[str, int] = {}
    for _, terrain, _ in modes:
        key = names[terrain] if 0 <= terrain < len(names) else str(terrain)
        counts[key] = counts.get(key, 0) + 1
    step("final", modes_received=counts, mode_samples=len(modes), **final)
    t = time.monotonic()
    sh(f"systemctl stop {UNIT}")
    step("stopped", seconds=round(time.monotonic() - t, 1), **show("ActiveState", "Result"))
    # 8. uninstall: units and venv gone, config and learned state kept (no --purge)
    out = sh(f"bash {SRC}/scripts/install-service.sh --uninstall 2>&1")
    step(
        "uninstalled",
        output=out.strip().splitlines()[-1:],
        unit_known=sh(f"systemctl cat {UNIT} >/dev/null 2>&1 && echo yes || echo no").strip(),
        venv_exists=VENV.exists(),
        config_kept=Path("/etc/exo-daemon/config.yaml").is_file(),
        state_kept=any(Path("/var/lib/private/exo-daemon").glob("ckpt-*.safetensors")),
    )
    results["ok"] = True
    save()


if __name__ == "__main__":
    try:
        main()
    except Exception as err:
        results["error"] = f"{type(err).__name__}: {err}"
        results["traceback"] = traceback.format_exc()
        try:
            results["journal"] = sh(
                "journalctl -b --no-pager -o short-monotonic | grep -v kernel: | tail -n 120", check=False
            )
            results["systemctl_status"] = sh(f"systemctl status {UNIT} --no-pager -l", check=False)
            results["varlib_at_failure"] = varlib()
            results["can_receivers_at_failure"] = can_receivers()
            # a crashed daemon: the kernel's segfault line names the library and offset
            results["kernel_log"] = sh("dmesg | grep -v -i -E 'audit|9p' | tail -n 60", check=False)
            results["unit_journal"] = sh(f"journalctl -u {UNIT} --no-pager -o cat | tail -n 80", check=False)
        except Exception:
            pass
        save()
        print(results["traceback"], flush=True)
    finally:
        subprocess.run("sync", shell=True)
        subprocess.run("systemctl poweroff --no-block", shell=True)
