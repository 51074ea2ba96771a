"""ZenohOutputs on real loopback sessions: a subscriber in another process, queryables, liveliness, labels."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import pytest
import zenoh

from exo_daemon.config import PAPER_TERRAINS, ConfigError, ZenohConfig, config_from_dict, digest
from exo_daemon.zenoh_link import protocol as P
from exo_daemon.zenoh_link.probe import ENCODINGS, ProbeProcess
from exo_daemon.zenoh_link.publisher import ZenohOutputs, publisher_matched
from exo_daemon.zenoh_link.session import ZenohLinkError, open_session, zenoh_config

from .conftest import Link, WaitUntil

SIGNALS = ("emg_a", "insole_b", "knee_c")


def make_outputs(link: Link, prefix: str, **kw: Any) -> ZenohOutputs:
    return ZenohOutputs(link.daemon, prefix, PAPER_TERRAINS, SIGNALS, **kw)


def test_mode_bytes_decoded_from_a_subscriber_in_another_process(link: Link, wait_until: WaitUntil) -> None:
    out = make_outputs(link, "t/xproc")
    probe = ProbeProcess(link.endpoint, out.keys.mode, count=5, encoding=ENCODINGS["mode"])
    try:
        probe.wait_ready()
        wait_until(out.mode_matched, "the probe's subscription")
        sent = []
        for i in range(5):
            msg = P.ModeMessage(i, 0.25 * (i % 5), 1000 + i, 3, 10**15 + i, P.mode_flags(fault=i == 4))
            assert out.publish_mode(
                msg.terrain, msg.confidence, tick=msg.tick, t_ns=msg.t_ns, model_version=3, fault=i == 4
            )
            sent.append(msg)
            time.sleep(0.03)  # one per tick, as the loop does: DROP discards bursts beyond the tx queue
        got = probe.samples()
    finally:
        probe.kill()
        out.close()
    assert probe.refused == 0  # every sample carried the protocol's encoding for the mode
    assert [raw for _, raw in got] == [P.encode_mode(m, 7) for m in sent]
    decoded = [P.decode_mode(raw, 7) for _, raw in got]
    assert decoded == sent
    assert decoded[4].fault and not decoded[3].fault


def test_a_killed_subscriber_does_not_hurt_the_publisher(link: Link, wait_until: WaitUntil) -> None:
    out = make_outputs(link, "t/deadpeer")
    probe = ProbeProcess(link.endpoint, out.keys.mode, count=10_000)
    try:
        probe.wait_ready()
        wait_until(out.mode_matched, "the probe's subscription")
        assert out.publish_mode(1, 0.5, tick=0, t_ns=0)
        probe.kill()  # SIGKILL: the peer vanishes without closing its session
        results = [out.publish_mode(1, 0.5, tick=i, t_ns=i) for i in range(1, 100)]
        wait_until(lambda: not out.mode_matched(), "the dead peer to be noticed", timeout_s=20.0)
        results += [out.publish_mode(2, 0.5, tick=i, t_ns=i) for i in range(100, 110)]
    finally:
        probe.kill()
        out.close()
    assert all(results)
    assert out.stats()["publish_errors"] == 0


def test_probs_predictions_and_status_reach_a_peer(link: Link, wait_until: WaitUntil) -> None:
    out = make_outputs(link, "t/arrays")
    got: dict[str, bytes] = {}
    subs = [
        link.peer.declare_subscriber(k, lambda s: got.__setitem__(str(s.key_expr), s.payload.to_bytes()))
        for k in (out.keys.probs, out.keys.predictions, out.keys.status)
    ]
    try:
        wait_until(lambda: publisher_matched(out._status), "the peer's subscriptions")
        probs = np.array([0.1, 0.6, 0.1, 0.1, 0.05, 0.05, 0.0])
        pred = np.array([[0.2, 0.4, 0.6]])
        actual = np.array([0.25, np.nan, 0.5])
        assert out.publish_probs(probs, tick=7, t_ns=70, model_version=2)
        assert out.publish_predictions(pred, actual, tick=7, t_ns=70, model_version=2)
        status = P.build_status(
            tick=7,
            t_ns=70,
            timing={"worst_ms": 1.5},
            faults=["stale_knee_l"],
            learning={"labels": 4},
            model_version=2,
        )
        assert out.publish_status(status)
        wait_until(lambda: len(got) == 3, "three messages")
    finally:
        for s in subs:
            s.undeclare()
        out.close()
    p = P.decode_probs(got[out.keys.probs], 7)
    np.testing.assert_allclose(p.probs, probs, rtol=1e-6)
    g = P.decode_predictions(got[out.keys.predictions], 3)
    np.testing.assert_allclose(g.predictions, pred, rtol=1e-6)
    assert np.isnan(g.actual[1]) and g.actual[2] == 0.5 and g.tick == 7
    st = P.decode_json(got[out.keys.status], P.STATUS_SCHEMA)
    assert st["faults"] == ["stale_knee_l"] and st["learning"] == {"labels": 4}
    assert st["zenoh"]["published"] == 2  # the status carries the link's counters from before it


def _get(session: zenoh.Session, key: str, expect: int = 1) -> list[tuple[str, bytes, bool]]:
    """Query until ``expect`` replies came (a fresh queryable takes a moment to reach the peer)."""
    end = time.monotonic() + 10.0
    while True:
        out = []
        for r in session.get(key, timeout=5.0):
            if r.ok is not None:
                out.append((str(r.ok.key_expr), r.ok.payload.to_bytes(), True))
            elif r.err is not None:
                out.append(("", r.err.payload.to_bytes(), False))
        if len(out) >= expect or time.monotonic() > end:
            return out
        time.sleep(0.05)


def test_queryables_answer_info_config_and_health(link: Link) -> None:
    health_faults: list[str] = ["stale_emg_a"]
    out = make_outputs(
        link,
        "t/query",
        info=lambda: {"version": "0.1.0", "model_version": 5, "prefix": "spoofed"},
        config=lambda: {"zenoh": {"prefix": "t/query"}},
        health=lambda: {"faults": list(health_faults), "tick": 12},
    )
    try:
        [(key, body, ok)] = _get(link.peer, out.keys.query("info"))
        info = P.decode_json(body, P.INFO_SCHEMA)
        assert ok and key == "t/query/query/info"
        assert info["terrains"] == list(PAPER_TERRAINS) and info["signals"] == list(SIGNALS)
        assert info["model_version"] == 5 and info["prefix"] == "t/query"  # our facts win over the provider's
        [(_, body, ok)] = _get(link.peer, out.keys.query("config"))
        assert ok and P.decode_json(body, P.CONFIG_SCHEMA)["zenoh"] == {"prefix": "t/query"}
        [(_, body, _)] = _get(link.peer, out.keys.query("health"))
        health = P.decode_json(body, P.HEALTH_SCHEMA)
        assert health["ok"] is False and health["faults"] == ["stale_emg_a"] and "zenoh" in health
        health_faults.clear()
        [(_, body, _)] = _get(link.peer, out.keys.query("health"))
        assert P.decode_json(body, P.HEALTH_SCHEMA)["ok"] is True
        assert sorted(k for k, _, _ in _get(link.peer, "t/query/query/*", expect=3)) == [
            "t/query/query/config",
            "t/query/query/health",
            "t/query/query/info",
        ]
    finally:
        out.close()


def test_a_failing_provider_gives_a_reply_error_and_is_counted(link: Link) -> None:
    def broken() -> dict[str, Any]:
        raise RuntimeError("health source unavailable")

    out = make_outputs(link, "t/qerr", health=broken)
    try:
        [(_, body, ok)] = _get(link.peer, out.keys.query("health"))
        assert not ok and "health source unavailable" in P.decode_json(body)["error"]
        [(_, body, ok)] = _get(link.peer, out.keys.query("config"))  # no config provider given
        assert not ok and "no config provider" in P.decode_json(body)["error"]
        assert out.stats()["query_errors"] == 2
    finally:
        out.close()


def test_liveliness_token_seen_and_lost_when_the_publisher_session_closes(
    link: Link, wait_until: WaitUntil
) -> None:
    events: list[zenoh.SampleKind] = []
    lock = threading.Lock()

    def on_token(sample: zenoh.Sample) -> None:
        with lock:
            events.append(sample.kind)

    watcher = link.daemon.liveliness().declare_subscriber("t/alive/alive", on_token, history=True)
    publisher_session = open_session(ZenohConfig(connect=(link.endpoint,)))
    try:
        out = ZenohOutputs(publisher_session, "t/alive", PAPER_TERRAINS, SIGNALS)
        wait_until(lambda: zenoh.SampleKind.PUT in events, "the liveliness token")
        assert out.publish_mode(0, 1.0, tick=0, t_ns=0)
        publisher_session.close()
        wait_until(lambda: zenoh.SampleKind.DELETE in events, "the token's withdrawal")
        assert events == [zenoh.SampleKind.PUT, zenoh.SampleKind.DELETE]
        assert not out.publish_mode(0, 1.0, tick=1, t_ns=1)  # closed session: counted, not raised
        assert out.stats()["publish_errors"] == 1
    finally:
        watcher.undeclare()
        publisher_session.close()


def _send_labels(link: Link, out: ZenohOutputs, payloads: list[bytes], wait_until: WaitUntil) -> None:
    pub = link.peer.declare_publisher(out.keys.label, congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        wait_until(lambda: publisher_matched(pub), "the label subscriber")
        for p in payloads:
            pub.put(p)
        wait_until(lambda: out.stats()["labels_received"] == len(payloads), f"{len(payloads)} labels")
    finally:
        pub.undeclare()


def test_labels_from_a_peer_arrive_and_unknown_terrains_are_rejected(
    link: Link, wait_until: WaitUntil
) -> None:
    out = make_outputs(link, "t/labels", label_rate_hz=100.0)
    try:
        payloads = [
            b'{"terrain": "stairs_up"}',
            b'{"terrain": "lava"}',
            P.encode_label(5, 7),
            b"\x01\x04\x09\x00",
        ]
        _send_labels(link, out, payloads, wait_until)
        assert out.poll_labels() == [2, 5]
        assert out.poll_labels() == []
        s = out.stats()
        assert (s["labels_accepted"], s["labels_rejected"]) == (2, 2)
        assert "out of range" in s["label_last_error"]
    finally:
        out.close()


def test_label_rate_limit_is_enforced(link: Link, wait_until: WaitUntil) -> None:
    out = make_outputs(link, "t/rate", label_rate_hz=3.0, clock=lambda: 100.0)  # frozen clock: no refill
    try:
        _send_labels(link, out, [P.encode_label(i % 7, 7) for i in range(10)], wait_until)
        assert out.poll_labels() == [0, 1, 2]
        assert out.stats()["labels_rate_limited"] == 7
    finally:
        out.close()


def test_label_queue_is_bounded(link: Link, wait_until: WaitUntil) -> None:
    out = make_outputs(link, "t/bounded", label_rate_hz=1000.0, label_queue=4, clock=lambda: 0.0)
    try:
        _send_labels(link, out, [P.encode_label(i % 7, 7) for i in range(10)], wait_until)
        assert out.stats()["labels_dropped"] == 6
        assert out.poll_labels() == [6, 0, 1, 2]  # the newest four, oldest first
    finally:
        out.close()


def test_bad_values_are_counted_never_raised(link: Link) -> None:
    out = make_outputs(link, "t/bad")
    try:
        assert not out.publish_mode(99, 0.5, tick=0, t_ns=0)
        assert not out.publish_mode(1, float("nan"), tick=0, t_ns=0)
        assert not out.publish_probs([0.5, 0.5], tick=0, t_ns=0)
        assert "2 values for 7 terrains" in out.stats()["last_error"]
        assert not out.publish_predictions([[0.1, 0.2, 0.3]], [0.1, 0.2], tick=0, t_ns=0)
        assert not out.publish_status({"x": object()})
        assert "TypeError" in out.stats()["last_error"]
        assert out.publish_mode(None, 0.0, tick=0, t_ns=0, safe_mode=True)
        s = out.stats()
        assert (s["publish_errors"], s["published"]) == (5, 1)
    finally:
        out.close()
    assert not out.publish_mode(1, 0.5, tick=0, t_ns=0)  # after close: still no exception


def test_session_config_comes_from_yaml_section() -> None:
    zc = zenoh_config(ZenohConfig(mode="client", connect=("tcp/127.0.0.1:7447",), prefix="a/b"))
    assert zc.get_json("mode") == '"client"'
    assert zc.get_json("connect/endpoints") == '["tcp/127.0.0.1:7447"]'
    assert zc.get_json("listen/endpoints") == "[]"  # listen nowhere unless told
    assert zc.get_json("scouting/multicast/enabled") == "false"


def test_bad_endpoint_and_unreachable_router_are_clear_errors() -> None:
    with pytest.raises(ZenohLinkError, match=r"zenoh\.connect"):
        zenoh_config(ZenohConfig(connect=("not-an-endpoint",)))
    with pytest.raises(ZenohLinkError, match="cannot open the Zenoh session"):
        open_session(ZenohConfig(mode="client", connect=("tcp/127.0.0.1:1",)))


@pytest.mark.parametrize("prefix", ["", "exo/", "/exo", "exo/*", "a//b", "exo/$x"])
def test_bad_prefix_is_a_config_error(prefix: str) -> None:
    with pytest.raises(ConfigError, match="prefix"):
        ZenohConfig(prefix=prefix)


def test_outputs_from_the_daemon_config(link: Link, wait_until: WaitUntil) -> None:
    cfg = config_from_dict({"zenoh": {"prefix": "t/fromcfg", "label_queue": 2, "label_rate_hz": 100.0}})
    out = ZenohOutputs.from_config(link.daemon, cfg, info=lambda: {"config_digest": digest(cfg)})
    try:
        [(_, body, _)] = _get(link.peer, "t/fromcfg/query/info")
        info = P.decode_json(body, P.INFO_SCHEMA)
        assert info["signals"] == list(cfg.montage.names) and len(info["signals"]) == 30
        assert info["config_digest"] == digest(cfg)
        [(_, body, _)] = _get(link.peer, "t/fromcfg/query/config")
        answered = P.decode_json(body, P.CONFIG_SCHEMA)
        assert answered["zenoh"]["prefix"] == "t/fromcfg" and answered["skc"]["prototypes"] == 5000
        _send_labels(link, out, [P.encode_label(i, 7) for i in range(4)], wait_until)
        assert out.poll_labels() == [2, 3]  # label_queue: 2 from the YAML
    finally:
        out.close()
