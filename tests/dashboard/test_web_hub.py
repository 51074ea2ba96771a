"""The web dashboard's Zenoh side (WebHub) against a live ZenohOutputs on loopback: what the page is
sent, the plot's cursor, labels accepted / refused, samples with a wrong encoding refused."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from exo_daemon.config import PAPER_TERRAINS
from exo_daemon.dashboard import main
from exo_daemon.dashboard.web import WebHub, parse_listen
from exo_daemon.zenoh_link import protocol as P
from exo_daemon.zenoh_link.publisher import ZenohOutputs

from .conftest import Link, wait_until

SIGNALS = ("emg_l_ta", "knee_l")


@pytest.fixture
def daemon(link: Link, request: pytest.FixtureRequest) -> Iterator[ZenohOutputs]:
    """The daemon's outputs under a fresh prefix; its health answer is a status-like document."""
    prefix = f"web/{request.node.name[-40:].replace('[', '_').replace(']', '_')}"
    rate = getattr(request, "param", 50.0)
    out = ZenohOutputs(
        link.daemon,
        prefix,
        PAPER_TERRAINS,
        SIGNALS,
        health=lambda: {
            "faults": [],
            "timing": {"misses": 0},
            "learning": {"updates": 3},
            "model_version": 1,
        },
        label_rate_hz=rate,
    )
    yield out
    out.close()


@pytest.fixture
def hub(link: Link, daemon: ZenohOutputs) -> Iterator[WebHub]:
    h = WebHub(link.peer, daemon.keys.prefix)
    h.start()
    wait_until(lambda: h.state.alive and h.state.terrains, "liveliness and the info answer")
    yield h
    h.close()


def _publish(out: ZenohOutputs, tick: int, terrain: int, manual: bool = False, contact: bool = False) -> None:
    t_ns = time.monotonic_ns()
    out.publish_mode(
        terrain, 0.75, tick=tick, t_ns=t_ns, model_version=4, manual_override=manual, at_contact=contact
    )
    probs = np.full(len(PAPER_TERRAINS), 0.05, dtype=np.float32)
    probs[terrain] = 0.7
    out.publish_probs(probs, tick=tick, t_ns=t_ns, model_version=4)
    out.publish_predictions([[0.25, 0.5]], [0.1 * (tick % 10), np.nan], tick=tick, t_ns=t_ns, model_version=4)


def test_snapshot_has_mode_probs_timeline_status_and_the_plot_follows_a_cursor(
    daemon: ZenohOutputs, hub: WebHub
) -> None:
    for k in range(10):
        _publish(daemon, k, 2, manual=True)
        time.sleep(0.01)
    for k in range(10, 20):
        _publish(daemon, k, 5, contact=k in (10, 15))
        time.sleep(0.01)
    status = P.build_status(
        tick=20,
        t_ns=0,
        timing={"misses": 2, "work_p99_ms": 1.5},
        faults=["CAN_BUS_OFF"],
        learning={},
        model_version=4,
    )
    daemon.publish_status(status)
    wait_until(lambda: hub.state.mode is not None and hub.state.mode.tick == 19, "the last mode")
    wait_until(lambda: (hub.state.status or {}).get("schema") == P.STATUS_SCHEMA, "the status")
    snap = hub.snapshot()
    json.dumps(snap, allow_nan=False)  # what the page gets is strict JSON
    assert snap["terrains"] == list(PAPER_TERRAINS) and snap["signals"] == list(SIGNALS)
    assert snap["alive"] is True and snap["groups"] == 1
    mode = snap["mode"]
    assert mode["terrain"] == PAPER_TERRAINS[5] and mode["confidence"] == 0.75 and not mode["manual"]
    assert mode["model_version"] == 4 and 0.0 <= snap["mode_age_s"] < 5.0
    assert snap["probs"][5] == pytest.approx(0.7)
    segments = snap["timeline"]["modes"]
    assert [(s[2], s[3]) for s in segments] == [(2, True), (5, False)]  # a manual segment, then the policy's
    assert all(-60.0 <= s[0] <= s[1] <= 0.0 for s in segments)
    switches = snap["timeline"]["switches"]  # one switch, at tick 10, at a foot contact
    assert [s[1:] for s in switches] == [[10, 2, 5, True, False]] and -60.0 <= switches[0][0] <= 0.0
    assert snap["status"]["faults"] == ["CAN_BUS_OFF"] and snap["status"]["timing"]["misses"] == 2

    wait_until(lambda: hub.predictions_since(1, 0)[1] == 20, "all 20 predictions")
    first, cursor = hub.predictions_since(1, 0)
    assert first is not None and first["reset"] and len(first["t"]) == 20 and cursor == 20
    assert first["pred"] == [[0.5] * 20] and first["actual"] == [None] * 20  # NaN actual: JSON null
    again, same = hub.predictions_since(1, cursor)
    assert again is not None and not again["reset"] and again["t"] == [] and same == cursor
    _publish(daemon, 20, 5)
    wait_until(lambda: hub.predictions_since(0, cursor)[1] == 21, "one more prediction")
    more, _ = hub.predictions_since(0, cursor)
    assert more is not None and not more["reset"] and more["pred"] == [[0.25]] and more["actual"] == [0.0]
    assert hub.predictions_since(7, 0) == (None, 0)  # no such signal


def test_a_label_press_reaches_the_daemon_and_is_confirmed(daemon: ZenohOutputs, hub: WebHub) -> None:
    wait_until(lambda: daemon.stats()["labels_received"] == 0 and hub.snapshot()["alive"], "a quiet start")
    answer = hub.send_label("stairs_up")
    assert answer["ok"] is True and answer["text"] == "accepted by the daemon", answer
    assert daemon.poll_labels() == [PAPER_TERRAINS.index("stairs_up")]
    assert hub.snapshot()["last_label"] == answer
    wait_until(lambda: hub.snapshot()["timeline"]["labels"], "the label on the timeline")
    assert hub.snapshot()["timeline"]["labels"][0][1] == PAPER_TERRAINS.index("stairs_up")


@pytest.mark.parametrize("daemon", [0.5], indirect=True)
def test_a_label_the_daemon_rate_limits_is_reported_refused(daemon: ZenohOutputs, hub: WebHub) -> None:
    assert hub.send_label("turn")["ok"] is True
    answer = hub.send_label("turn")  # within the same second, at 0.5 labels a second
    assert answer["ok"] is False and "too many labels" in answer["text"], answer


def test_unknown_terrain_and_a_daemon_without_a_label_subscriber_are_refused(link: Link, hub: WebHub) -> None:
    answer = hub.send_label("lava")
    assert answer["ok"] is False and "unknown terrain" in answer["text"]
    # A daemon whose label subscriber this dashboard cannot see (as its access control does to
    # peers that are not label publishers, docs/security.md): alive, but nobody to take the label.
    prefix = "web/deaf"
    token = link.daemon.liveliness().declare_token(P.Keys(prefix).alive)
    info = link.daemon.declare_queryable(
        P.Keys(prefix).query("info"),
        lambda q: q.reply(
            q.key_expr,
            P.encode_json(
                {
                    "schema": P.INFO_SCHEMA,
                    "protocol_version": 1,
                    "prefix": prefix,
                    "terrains": list(PAPER_TERRAINS),
                    "signals": list(SIGNALS),
                }
            ),
        ),
    )
    deaf = WebHub(link.peer, prefix)
    deaf.start()
    try:
        wait_until(lambda: deaf.state.alive and deaf.state.terrains, "the deaf daemon's token and info")
        answer = deaf.send_label("stairs_up")
        assert answer["ok"] is False and "access control" in answer["text"], answer
    finally:
        deaf.close()
        info.undeclare()
        token.undeclare()


def test_samples_with_another_encoding_are_refused(link: Link, daemon: ZenohOutputs, hub: WebHub) -> None:
    msg = P.encode_mode(P.ModeMessage(1, 0.5, 1, 0, 0), len(PAPER_TERRAINS))
    link.daemon.put(daemon.keys.mode, msg, encoding=zenoh.Encoding.ZENOH_BYTES)
    wait_until(lambda: hub.state.bad_messages >= 1, "the refusal")
    assert hub.state.mode is None and "encoding zenoh/bytes" in hub.state.last_error


def test_status_falls_back_to_the_health_answer(daemon: ZenohOutputs, hub: WebHub) -> None:
    """A daemon whose status is missing or refused: the page shows the health answer instead."""
    wait_until(lambda: hub.state.status is not None, "the health fallback", timeout_s=10.0)
    status = hub.snapshot()["status"]
    assert status["source"] == "health" and status["learning"] == {"updates": 3}


def test_listen_must_be_host_and_port(capsys: pytest.CaptureFixture[str]) -> None:
    assert parse_listen("127.0.0.1:8080") == ("127.0.0.1", 8080)
    assert parse_listen("[::1]:0") == ("::1", 0)
    for bad in ("8080", "127.0.0.1:", "127.0.0.1:http", ":80", "h:70000"):
        with pytest.raises(ValueError, match="HOST:PORT"):
            parse_listen(bad)
    assert main(["--web", "--listen", "nowhere", "--connect", "tcp/127.0.0.1:7447"]) == 2
    assert "HOST:PORT" in capsys.readouterr().err
