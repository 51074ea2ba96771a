"""Bad files at the command line, as a new user would pass them: every command that reads a file gives
one line naming the file and what is wrong, and exit status 2 — never a traceback.

Fixed cases first (a corrupt BLF, a CSV that is not a python-can log, a folder without HuGaDB files),
then Hypothesis over the bytes of each command's file inputs: ``exo-daemon replay LOG --lockstep`` (every
log suffix python-can reads), ``exo-daemon check-config``, ``firmware-sim record --scenario`` and
``--config``, ``firmware-sim convert hugadb`` on a folder holding one bad recording. Runs the entry
points in this process (``main(argv)``), so an escaping exception fails the example.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import yaml
from fuzz_common import examples
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from exo_daemon.cli import main as exo_main
from firmware_sim.cli import main as sim_main

SMALL = {
    "skc": {"prototypes": 100, "active": [10, 5, 2]},
    "policy": {"encoder": [8], "head": [8]},
    "learner": {"buffer_capacity": 16, "batch_recent": 2, "batch_replay": 2, "calibration_samples": 8},
}
CLI_FUZZ = settings(
    max_examples=examples(60, 20),  # each example runs a whole command (~0.1 s)
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
LOG_SUFFIXES = [".blf", ".asc", ".csv", ".log", ".trc"]


@pytest.fixture(scope="module")
def small_config() -> Path:
    d = Path(tempfile.mkdtemp(prefix="cli-fuzz-"))
    path = d / "small.yaml"
    path.write_text(yaml.safe_dump(SMALL))
    path.chmod(0o644)
    return path


def _cli(argv: list[str]) -> subprocess.CompletedProcess[str]:
    code = "import sys; from exo_daemon.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=300)


def _one_error_line(err: str, name: str) -> None:
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines, "no error message"
    assert "Traceback" not in err, err
    last = lines[-1]
    assert name in last, err


@pytest.mark.parametrize(
    ("name", "content", "what"),
    [
        ("garbage.blf", b"\x00\x17not a blf file at all" * 40, "BLFParseError"),
        ("bad.csv", b"a,b\n1,2\n", "not enough values to unpack"),
        ("bad.asc", b"\xff\xfe\x00binary", "not a valid .asc CAN log"),
        ("empty.blf", b"", "not a valid .blf CAN log"),
        ("header.csv", b"timestamp,arbitration_id,extended,remote,error,dlc,data\n", "no CAN frames"),
        ("log.txt", b"hello\n", "unknown log format '.txt'"),
    ],
)
def test_replay_of_a_bad_log_is_one_line_and_exit_2(
    tmp_path: Path, small_config: Path, name: str, content: bytes, what: str
) -> None:
    log = tmp_path / name
    log.write_bytes(content)
    p = _cli(["replay", str(log), "--lockstep", "--config", str(small_config)])
    assert p.returncode == 2, p.stdout + p.stderr
    _one_error_line(p.stderr, str(log))
    assert what in p.stderr


def test_replay_of_a_missing_log(tmp_path: Path) -> None:
    p = _cli(["replay", str(tmp_path / "nope.blf"), "--lockstep"])
    assert p.returncode == 2 and "nope.blf: no such log file" in p.stderr


def test_convert_of_a_folder_without_hugadb_files_is_an_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "readme.txt").write_text("not hugadb")
    assert sim_main(["convert", "hugadb", str(tmp_path / "in"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    _one_error_line(err, str(tmp_path / "in"))
    assert "no HuGaDB recordings" in err and not (tmp_path / "out" / "summary.json").exists()
    assert sim_main(["convert", "hugadb", str(tmp_path / "nowhere"), "--out", str(tmp_path / "out")]) == 2
    assert "no such folder" in capsys.readouterr().err


def _ok_or_named(rc: int, err: str, name: str) -> None:
    assert rc in (0, 2), (rc, err)
    if rc == 2:
        _one_error_line(err, name)


LOG_BYTES = st.one_of(
    st.binary(max_size=400),
    st.text(alphabet="0123456789abcdef ,.;\n\t#xXdRrT-", max_size=300).map(str.encode),
    st.builds(
        lambda rows: ("timestamp,arbitration_id,extended,remote,error,dlc,data\n" + rows).encode(),
        st.text(alphabet="0123456789abcdefx,.\n-", max_size=200),
    ),
)


@CLI_FUZZ
@given(data=LOG_BYTES, suffix=st.sampled_from(LOG_SUFFIXES))
def test_replay_lockstep_on_any_bytes(
    tmp_path_factory: pytest.TempPathFactory,
    small_config: Path,
    data: bytes,
    suffix: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    log = tmp_path_factory.mktemp("log") / f"fuzz{suffix}"
    log.write_bytes(data)
    rc = exo_main(["replay", str(log), "--lockstep", "--config", str(small_config)])
    _ok_or_named(rc, capsys.readouterr().err, str(log))


YAML_BYTES = st.one_of(
    st.binary(max_size=200),
    st.text(alphabet="abcdefgsm: -[]{},\n\t'\"0123456789.#&*!|>", max_size=200).map(str.encode),
)


@CLI_FUZZ
@given(data=YAML_BYTES)
def test_check_config_on_any_bytes(
    tmp_path_factory: pytest.TempPathFactory, data: bytes, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path_factory.mktemp("cfg") / "c.yaml"
    path.write_bytes(data)
    path.chmod(0o644)
    rc = exo_main(["check-config", str(path)])
    _ok_or_named(rc, capsys.readouterr().err, str(path))


@pytest.mark.parametrize(
    "argv",
    [
        ["bench", "--realtime-seconds", "0", "--ticks", "1"],
        ["run"],
        ["replay", "missing.blf", "--lockstep"],
        ["eval", "--dataset", "synthetic", "--participants", "01", "--max-steps", "5", "--out", "OUT"],
        ["train", "--dataset", "synthetic", "--participants", "01", "--out", "OUT/m.safetensors"],
    ],
    ids=["bench", "run", "replay", "eval", "train"],
)
def test_every_command_names_the_bad_key_of_its_config(
    argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("loop:\n  rate_hz: -1\n")
    bad.chmod(0o644)
    argv = [a.replace("OUT", str(tmp_path / "out")) for a in argv]
    rc = exo_main([*argv, "--config", str(bad)])
    err = capsys.readouterr().err
    assert rc == 2, err
    _one_error_line(err, "loop.rate_hz")


@CLI_FUZZ
@given(data=YAML_BYTES, which=st.sampled_from(["--scenario", "--config"]))
def test_firmware_sim_record_on_any_scenario_or_config_bytes(
    tmp_path_factory: pytest.TempPathFactory, data: bytes, which: str, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path_factory.mktemp("sim")
    path = d / "input.yaml"
    path.write_bytes(data)
    path.chmod(0o644)
    rc = sim_main(["record", "--out", str(d / "out.csv"), "--duration", "0.2", which, str(path)])
    _ok_or_named(rc, capsys.readouterr().err, str(path))


@CLI_FUZZ
@given(data=st.one_of(st.binary(max_size=300), st.text(max_size=300).map(str.encode)))
def test_firmware_sim_convert_on_a_bad_recording(
    tmp_path_factory: pytest.TempPathFactory, data: bytes, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path_factory.mktemp("hg")
    (d / "in").mkdir()
    rec = d / "in" / "HuGaDB_v1_various_01_00.txt"
    rec.write_bytes(data)
    rc = sim_main(["convert", "hugadb", str(d / "in"), "--out", str(d / "out")])
    _ok_or_named(rc, capsys.readouterr().err, rec.name)
