"""Bad input as a new user types it, through the command lines: one line naming the problem and exit
code 2 (or a warning where the run can go on), and never a summary that says something false."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from exo_daemon import __version__, cli
from exo_daemon import dashboard as dashboard_cli
from exo_daemon.canbus.replay import LOG_SUFFIXES
from exo_daemon.model import PAPER_MODEL
from exo_daemon.zenoh_link import protocol as P
from exo_daemon.zenoh_link.session import loopback_endpoint
from firmware_sim import cli as sim_cli

OTHER_MONTAGE = "packaged:hugadb_acc_emg"  # a shipped model of HuGaDB's montage, not the demo's paper30


def _one_line(err: str) -> str:
    """The error output, which must be exactly one line free of Rust debug wrapping and build paths."""
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, lines
    assert ".rs:" not in lines[0] and "Json5Err" not in lines[0] and ".cargo" not in lines[0], lines[0]
    return lines[0]


def _record(tmp_path: Path, suffix: str, seconds: float = 4.0) -> Path:
    out = tmp_path / f"walk{suffix}"
    assert sim_cli.main(["record", "--duration", str(seconds), "--out", str(out)]) == 0
    return out


def _cut(path: Path, fraction: float) -> Path:
    data = path.read_bytes()
    cut = path.with_name(f"cut{path.suffix}")
    cut.write_bytes(data[: int(len(data) * fraction)])
    return cut


# --- an explicit --init that cannot be used stops the run --------------------------------------------


def test_demo_init_for_another_montage_is_refused_before_anything_runs(
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv = ["demo", "--init", OTHER_MONTAGE, "--seconds", "1", "--warmup-seconds", "0"]
    assert cli.main(argv) == 2
    out, err = capsys.readouterr()
    line = _one_line(err)
    assert line.startswith("exo-daemon demo: --init: ") and "montage 'hugadb_acc_emg'" in line
    assert "paper30" in line
    assert "summary" not in out and "started from" not in out and "Zenoh:" not in out  # nothing started


def test_run_init_for_another_montage_is_refused_before_anything_starts(tmp_path: Path) -> None:
    config = tmp_path / "config.yaml"
    config.write_text(f"checkpoint:\n  directory: {tmp_path / 'state'}\n", encoding="utf-8")
    # a subprocess with a timeout: were the model not refused, the service would wait for its CAN bus
    argv = [sys.executable, "-m", "exo_daemon.cli", "run", "--config", str(config), "--init", OTHER_MONTAGE]
    res = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert res.returncode == 2
    line = _one_line(res.stderr)
    assert line.startswith("exo-daemon run: --init: ") and "montage 'hugadb_acc_emg'" in line
    assert res.stdout == "" and not (tmp_path / "state").exists()


def test_replay_init_starts_the_lockstep_replay_from_the_model(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _record(tmp_path, ".blf", seconds=3.0)
    capsys.readouterr()
    fresh, model = tmp_path / "fresh.json", tmp_path / "model.json"
    assert cli.main(["replay", str(log), "--lockstep", "--json", str(fresh)]) == 0
    assert cli.main(["replay", str(log), "--lockstep", "--init", PAPER_MODEL, "--json", str(model)]) == 0
    f, m = json.loads(fresh.read_text()), json.loads(model.read_text())
    assert (f["init"], f["restore"]) == ("", "fresh_start")
    assert (m["init"], m["restore"]) == (PAPER_MODEL, "initial_model")
    assert m["ticks"] == f["ticks"] > 90  # the same log, 3 s at 33 Hz
    # untrained, the policy is blocked on every tick; from the model, on none
    assert f["faults"].get("MODEL_UNTRAINED") == f["ticks"] and "MODEL_UNTRAINED" not in m["faults"]
    assert m["learner_updates"] > f["learner_updates"] + 10_000  # the model's own optimizer steps


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--lockstep", "--init", OTHER_MONTAGE], "montage 'hugadb_acc_emg'"),
        (["--init", PAPER_MODEL], "--init needs --lockstep"),
        (["--lockstep", "--init", "no/such/model.safetensors"], "no such file"),
    ],
)
def test_replay_init_that_cannot_be_used_is_refused(
    argv: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _record(tmp_path, ".csv", seconds=0.5)
    capsys.readouterr()
    assert cli.main(["replay", str(log), *argv]) == 2
    out, err = capsys.readouterr()
    assert needle in _one_line(err) and out == ""  # no summary


# --- a log that ended early -------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_a_truncated_log_says_how_much_it_read_and_strict_refuses_it(
    suffix: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole = _record(tmp_path, suffix)
    cut = _cut(whole, 0.55)  # mid-file: for .asc mid-line too
    capsys.readouterr()
    full_json, cut_json = tmp_path / "full.json", tmp_path / "cut.json"
    assert cli.main(["replay", str(whole), "--lockstep", "--json", str(full_json)]) == 0
    assert "ended early" not in capsys.readouterr().err  # an intact log: no warning
    assert cli.main(["replay", str(cut), "--lockstep", "--json", str(cut_json)]) == 0
    err = capsys.readouterr().err
    warning = [line for line in err.splitlines() if "ended early" in line]
    assert len(warning) == 1 and warning[0].startswith("exo-daemon replay: warning: ")
    full, part = json.loads(full_json.read_text()), json.loads(cut_json.read_text())
    assert full["log_ended_early"] is None and part["log_ended_early"] in warning[0]
    read = int(warning[0].split("read ")[1].split(" frames")[0])
    seconds = float(warning[0].split(" frames (")[1].split(" s of log")[0])
    assert read > 0 and 1.0 < seconds < 3.5  # about 55 % of the 4 s walk
    assert part["ticks"] < full["ticks"]
    assert cli.main(["replay", str(cut), "--lockstep", "--strict"]) == 2
    out, err = capsys.readouterr()
    assert "ended early" in _one_line(err) and "--strict" in err and out == ""


# --- a model with another ensemble size -------------------------------------------------------------


def test_eval_refuses_a_model_with_another_policy_members_before_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "one_member.yaml"
    config.write_text("policy:\n  members: 1\n", encoding="utf-8")
    out = tmp_path / "eval"
    argv = ["eval", "--dataset", "synthetic", "--protocol", "frozen", "--init", PAPER_MODEL]
    argv += ["--config", str(config), "--participants", "00", "--max-steps", "40", "--jobs", "1"]
    assert cli.main([*argv, "--out", str(out)]) == 2  # a refusal, not a participant failure (1)
    line = _one_line(capsys.readouterr().err)
    assert "ensemble of 3" in line and "policy.members = 1" in line and "failed" not in line
    assert not (out / "report.json").exists()


# --- numbers that make no sense -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--seconds", "-5"], "--seconds must be a positive number; got -5"),
        (["--seconds", "0"], "--seconds must be a positive number; got 0"),
        (["--warmup-seconds", "-1"], "--warmup-seconds must be 0 or more; got -1"),
    ],
)
def test_demo_refuses_negative_durations(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["demo", *argv]) == 2
    out, err = capsys.readouterr()
    assert needle in _one_line(err) and "warm-up" not in out and "summary" not in out


@pytest.mark.parametrize("command", ["record", "run"])
def test_firmware_sim_refuses_a_negative_duration(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "x.blf"
    where = ["--out", str(out)] if command == "record" else ["--interface", "virtual", "--fast"]
    assert sim_cli.main([command, "--duration", "-1", *where]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line == "firmware-sim: error: --duration must be a positive number of seconds; got -1"
    assert not out.exists()  # nothing written


# --- a log format that replay cannot read back --------------------------------------------------------


def test_record_refuses_a_format_replay_cannot_read(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "x.txt"
    assert sim_cli.main(["record", "--duration", "0.5", "--out", str(out)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "unknown log format '.txt'" in line and ".blf" in line and ".asc" in line
    assert not out.exists()
    assert ".txt" not in LOG_SUFFIXES and {".asc", ".blf", ".csv", ".log", ".trc"} <= set(LOG_SUFFIXES)


@pytest.mark.parametrize("suffix", [".trc", ".log", ".asc.gz"])
def test_every_format_record_accepts_is_one_replay_reads(
    suffix: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _record(tmp_path, suffix, seconds=1.0)
    capsys.readouterr()
    summary = tmp_path / "s.json"
    assert cli.main(["replay", str(log), "--lockstep", "--json", str(summary)]) == 0
    assert 30 <= json.loads(summary.read_text())["ticks"] <= 36  # 1 s at 33 Hz


# --- Zenoh endpoints --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("endpoint", "needle"),
    [
        ("foo", "endpoint 'foo': not of the form <protocol>/<address>"),
        ("tcp/127.0.0.1:99999", "port '99999' is not a number"),
        ("tcp/127.0.0.1", "needs a host and a port"),
        ("tpc/127.0.0.1:7447", "unknown protocol 'tpc'"),
    ],
)
def test_a_bad_listen_endpoint_is_one_clear_line(
    endpoint: str, needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["demo", "--seconds", "1", "--warmup-seconds", "0", "--listen", endpoint]) == 2
    out, err = capsys.readouterr()
    line = _one_line(err)
    assert line.startswith("exo-daemon demo: zenoh.listen: ") and needle in line
    assert "e.g. tcp/127.0.0.1:7447" in line and out == ""


def test_a_listen_endpoint_zenoh_cannot_bind_is_one_line_without_rust_paths(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # well formed, but an address of no local interface (TEST-NET-1): Zenoh's own error, cleaned
    assert (
        cli.main(["demo", "--seconds", "1", "--warmup-seconds", "0", "--listen", "tcp/192.0.2.1:7447"]) == 2
    )
    assert "cannot open the Zenoh session" in _one_line(capsys.readouterr().err)


def test_a_bad_connect_endpoint_is_one_clear_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert dashboard_cli.main(["--connect", "127.0.0.1:7447", "--once", "--timeout", "1"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("exo-dashboard: zenoh.connect: endpoint '127.0.0.1:7447': ")


# --- query/info tells which build, model and config answer ------------------------------------------


def _get(session: zenoh.Session, key: str, timeout_s: float = 20.0) -> dict[str, Any]:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for reply in session.get(key, timeout=1.0):
            if reply.ok is not None:
                return P.decode_json(reply.ok.payload.to_bytes())
        time.sleep(0.2)
    raise AssertionError(f"no reply on {key} in {timeout_s} s")


def test_demo_query_info_holds_version_model_version_and_config_digest(tmp_path: Path) -> None:
    endpoint = loopback_endpoint()
    summary = tmp_path / "demo.json"
    argv = ["demo", "--seconds", "8", "--warmup-seconds", "0", "--listen", endpoint, "--json", str(summary)]
    rc: list[int] = []
    demo = threading.Thread(target=lambda: rc.append(cli.main(argv)), daemon=True)
    demo.start()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    time.sleep(1.0)  # the demo opens its session first
    session = zenoh.open(conf)
    try:
        info = _get(session, "exo/query/info")
        config = _get(session, "exo/query/config")
    finally:
        session.close()
        demo.join(120.0)
    assert rc == [0]
    assert info["schema"] == P.INFO_SCHEMA and info["version"] == __version__
    # the digest is the running config's: recomputed here from the config the daemon answers with
    running = {k: v for k, v in config.items() if k != "schema"}
    text = json.dumps(running, sort_keys=True, separators=(",", ":"))
    assert info["config_digest"] == hashlib.sha256(text.encode()).hexdigest()
    assert isinstance(info["model_version"], int)
    assert 0 <= info["model_version"] <= json.loads(summary.read_text())["model_version"]
