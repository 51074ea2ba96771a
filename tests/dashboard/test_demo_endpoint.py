"""Attaching a dashboard to the demo: ``exo-daemon demo --listen ENDPOINT`` and what it prints."""

from __future__ import annotations

import pytest

from exo_daemon import cli
from exo_daemon.daemon.demo import watch_commands

from .conftest import Link


def test_the_demo_prints_its_endpoint_and_the_two_watch_commands() -> None:
    text = watch_commands("tcp/127.0.0.1:7447", "exo")
    assert "the daemon listens on tcp/127.0.0.1:7447" in text
    assert "exo-dashboard --connect tcp/127.0.0.1:7447\n" in text
    assert "exo-dashboard --web --connect tcp/127.0.0.1:7447 " in text and "http://127.0.0.1:8080/" in text
    assert "--prefix lab/exo1" in watch_commands("tcp/127.0.0.1:7447", "lab/exo1")


def test_demo_listen_fixes_the_endpoint_and_a_taken_one_is_a_clear_error(
    link: Link, capsys: pytest.CaptureFixture[str]
) -> None:
    args = cli.build_parser().parse_args(["demo", "--listen", "tcp/127.0.0.1:7447"])
    assert args.listen == "tcp/127.0.0.1:7447"
    assert cli.build_parser().parse_args(["demo"]).listen is None  # default: a free loopback port
    taken = link.endpoint  # the fixture's "daemon" session listens there
    assert cli.main(["demo", "--seconds", "1", "--warmup-seconds", "0", "--listen", taken]) == 2
    err = capsys.readouterr().err
    assert "exo-daemon demo: cannot open the Zenoh session" in err and taken in err
