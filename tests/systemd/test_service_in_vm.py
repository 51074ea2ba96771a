"""The service under a real systemd: a VM whose PID 1 is systemd, the project installed by
scripts/install-service.sh, the whole daemon on vcan0 (tools/systemd_vm.py boots it,
tests/systemd/vm_driver.py runs inside; docs/deployment.md).

One VM boot checks, in order: READY only once vcan0 exists (the unit waits, activating, with the
reason in its status), the nodes feed it, a Zenoh subscriber receives modes, a SIGSTOPped daemon is
killed by the watchdog and restarted onto its checkpoint, vcan0 down/up is a bus fault then recovery,
error frames injected on vcan0 drive bus-off / passive / restart, and systemd-analyze security scores
the unit ≤ 2.5. Never skips: a machine that cannot boot the VM fails it. The CPU is emulated, so it is
the slowest test: 19 minutes here with the root file system cached (~/.cache/exo-daemon/systemd-vm),
30 with it built from scratch (3 of them) on a more loaded machine (docs/deployment.md, "Where the time
goes").
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from tools.systemd_vm import run_driver_in_vm
from tools.vm import VmError

# In the default run; `-m systemd_vm` selects it alone, `-m "not systemd_vm"` leaves it out.
pytestmark = [pytest.mark.systemd_vm, pytest.mark.long]

REPO = Path(__file__).resolve().parents[2]


def _live(text: str) -> None:
    sys.stdout.write(text)
    sys.stdout.flush()


@pytest.fixture(scope="module")
def vm(request: pytest.FixtureRequest) -> dict[str, object]:
    capman = request.config.pluginmanager.getplugin("capturemanager")
    with capman.global_and_fixture_disabled() if capman else _null():
        print("\n--- systemd VM: building/reusing the root file system, then booting systemd ---", flush=True)
        try:
            run = run_driver_in_vm(REPO, on_output=_live)
        except VmError as err:
            pytest.fail(f"cannot run the systemd VM: {err}")
        summary = (
            f"systemd VM: wall {run.wall_time_s:.0f} s (root file system {run.build_time_s:.0f} s, "
            f"VM boot + driver {run.boot_time_s:.0f} s)"
        )
        print(f"\n--- {summary} ---", flush=True)
    res = dict(run.results)
    res["_summary"] = summary
    for name in ("watchdog_restart", "final", "security"):
        if name in res.get("steps", {}):  # type: ignore[operator]
            print(f"{name}: {json.dumps(res['steps'][name])}")  # type: ignore[index]
    assert not run.timed_out, f"the VM hit its timeout; driver log:\n{run.log[-4000:]}"
    assert res.get("ok"), (
        f"driver failed: {res.get('error')}\n{res.get('traceback', '')}\n--- journal ---\n"
        f"{res.get('journal', '')}\n--- status ---\n{res.get('systemctl_status', '')}\n"
        f"--- CAN receivers ---\n{res.get('can_receivers_at_failure', '')}\n--- driver log ---\n"
        f"{run.log[-4000:]}\n--- console ---\n{run.console[-2000:]}"
    )
    return res


class _null:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def steps(vm: dict[str, object]) -> dict[str, dict[str, object]]:
    return vm["steps"]  # type: ignore[return-value]


@pytest.mark.slow
def test_install_enables_the_unit(vm: dict[str, object]) -> None:
    s = steps(vm)
    assert s["enabled"]["is_enabled"] == "enabled"
    assert any("CPU build" in line for line in s["install"]["output"])  # type: ignore[union-attr]


@pytest.mark.slow
def test_ready_only_once_the_bus_exists(vm: dict[str, object]) -> None:
    s = steps(vm)
    assert s["waiting_for_bus"]["ActiveState"] == "activating"
    assert "vcan0" in str(s["waiting_for_bus"]["StatusText"])
    assert s["still_waiting"]["ActiveState"] == "activating" and s["still_waiting"]["NRestarts"] == "0"
    assert s["active_after_ready"]["ActiveState"] == "active"
    assert not str(s["active_after_ready"]["StatusText"]).startswith("waiting")  # READY's own status


@pytest.mark.slow
def test_firmware_sim_on_vcan0_feeds_it_and_a_subscriber_receives_modes(vm: dict[str, object]) -> None:
    fed = steps(vm)["fed"]
    assert int(fed["mode_samples"]) >= 30  # type: ignore[call-overload]
    assert fed["mode_encodings"] == ["application/octet-stream;exo.mode.v1"]
    final = steps(vm)["final"]
    assert sum(final["modes_received"].values()) == final["mode_samples"]  # type: ignore[union-attr]


@pytest.mark.slow
def test_the_watchdog_restarts_a_stopped_daemon_and_it_resumes_from_its_checkpoint(
    vm: dict[str, object],
) -> None:
    w = steps(vm)["watchdog_restart"]
    before = steps(vm)["before_sigstop"]
    assert before["NRestarts"] == "0"  # no restart before the SIGSTOP (the loop kept its watchdog)
    assert w["systemctl_show"] == ["NRestarts=1", "ActiveState=active"] or w["systemctl_show"] == [
        "ActiveState=active",
        "NRestarts=1",
    ]
    assert w["main_pid_after"] != w["main_pid_before"]
    assert w["restore"] == "restored", w["restore_reasons"]
    # The driver stopped the daemon after a checkpoint holding at least 20 learner updates (it starts
    # untrained): the restart must bring those back. How many more the daemon reached before the stop
    # depends on the emulated CPU's speed against the checkpoint interval, so it is not a bound.
    assert int(w["learner_updates_after"]) >= 20 and int(before["learner_updates"]) >= 20  # type: ignore[call-overload]
    assert any("watchdog" in line.lower() for line in w["journal"])  # type: ignore[union-attr]


@pytest.mark.slow
def test_vcan0_down_then_up_is_a_bus_fault_then_recovery(vm: dict[str, object]) -> None:
    link = steps(vm)["link_down_up"]
    assert "CAN_BUS_OFF" in link["down_faults"]  # type: ignore[operator]
    assert "CAN_BUS_OFF" not in link["recovered_faults"]  # type: ignore[operator]


@pytest.mark.slow
def test_error_frames_injected_on_vcan0_drive_bus_off_passive_and_restart(vm: dict[str, object]) -> None:
    e = steps(vm)["error_frames_on_vcan0"]
    assert "CAN_BUS_OFF" in e["busoff_faults"]  # type: ignore[operator]
    assert "CAN_BUS_OFF: bus state 'bus_off'" in e["busoff_details"]  # type: ignore[operator]
    assert "CAN_BUS_OFF" not in e["after_restarted_faults"]  # type: ignore[operator]
    assert any("error-passive" in d for d in e["passive_details"])  # type: ignore[union-attr]


@pytest.mark.slow
def test_systemd_analyze_security_online_is_at_most_2_5(vm: dict[str, object]) -> None:
    score = steps(vm)["security"]["score"]
    assert score is not None and float(score) <= 2.5, steps(vm)["security"]  # type: ignore[arg-type]


@pytest.mark.slow
def test_it_stops_cleanly(vm: dict[str, object]) -> None:
    stopped = steps(vm)["stopped"]
    assert stopped["ActiveState"] == "inactive" and stopped["Result"] == "success"


@pytest.mark.slow
def test_uninstall_removes_the_units_and_venv_and_keeps_config_and_state(vm: dict[str, object]) -> None:
    u = steps(vm)["uninstalled"]
    assert u["unit_known"] == "no" and u["venv_exists"] is False
    assert u["config_kept"] is True and u["state_kept"] is True
