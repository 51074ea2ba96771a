"""The Zenoh contract's edges, live on loopback TLS: a peer the ACL does not allow cannot publish onto the
daemon's output keys, a daemon certificate for another name is refused by a client that checks names,
and subscribers refuse samples whose encoding is not the one docs/protocol.md gives the key.

Each negative check has a positive control on the same kind of session, so "nothing arrived" means
"was refused", not "was too slow".
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from exo_daemon.config import PAPER_TERRAINS, ZenohACLConfig, ZenohConfig, ZenohTLSConfig
from exo_daemon.zenoh_link.probe import ENCODINGS, ProbeProcess, encoding_ok
from exo_daemon.zenoh_link.protocol import Keys, ModeMessage, encode_mode
from exo_daemon.zenoh_link.publisher import ZenohOutputs
from exo_daemon.zenoh_link.session import open_session

from .conftest import PKI, Identity
from .test_tls_acl import PREFIX, Daemon, Peer, _client_tls, _open_daemon, _tls_endpoint

KEYS = Keys(PREFIX)
FORGED = encode_mode(ModeMessage(terrain=5, confidence=1.0, tick=999_999, model_version=0, t_ns=1))


class Watch:
    """A subscriber in the daemon's own session on its output keys: what reaches the daemon's key space."""

    def __init__(self, session: zenoh.Session) -> None:
        self.got: list[bytes] = []
        self.lock = threading.Lock()
        self.subs = [session.declare_subscriber(k, self._on) for k in (KEYS.mode, KEYS.status)]

    def _on(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.got.append(sample.payload.to_bytes())

    def forged(self) -> int:
        with self.lock:
            return sum(1 for g in self.got if g == FORGED or g == b'{"forged": true}')

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def _forge_until(peer: Peer, daemon: Daemon, watch: Watch, seconds: float) -> None:
    assert peer.session is not None
    end = time.monotonic() + seconds
    while time.monotonic() < end and not watch.forged():
        peer.session.put(KEYS.mode, FORGED)
        peer.session.put(KEYS.status, b'{"forged": true}')
        daemon.step()
        time.sleep(0.02)


@pytest.fixture(scope="module")
def open_daemon(pki: PKI) -> Iterator[Daemon]:
    """TLS with mutual authentication but no ACL: the positive control for forged puts."""
    d = _open_daemon(pki, ZenohACLConfig())
    yield d
    d.outputs.close()
    d.session.close()


@pytest.fixture(scope="module")
def acl_daemon(pki: PKI) -> Iterator[Daemon]:
    acl = ZenohACLConfig(
        enabled=True, label_publishers=(pki.labeler.cn,), mode_subscribers=(pki.labeler.cn, pki.viewer.cn)
    )
    d = _open_daemon(pki, acl)
    yield d
    d.outputs.close()
    d.session.close()


def test_without_acl_a_peer_could_put_onto_the_output_keys(pki: PKI, open_daemon: Daemon) -> None:
    """The control: the path exists, so the ACL test below measures the ACL."""
    watch = Watch(open_daemon.session)
    peer = Peer(open_daemon.endpoint, _client_tls(pki, pki.stranger), terrain=0)
    try:
        _forge_until(peer, open_daemon, watch, seconds=20.0)
        assert watch.forged() > 0
    finally:
        peer.close()
        watch.close()


@pytest.mark.parametrize("who", ["stranger", "viewer", "labeler"])
def test_a_peer_the_acl_does_not_allow_cannot_publish_onto_the_output_keys(
    pki: PKI, acl_daemon: Daemon, who: str
) -> None:
    watch = Watch(acl_daemon.session)
    ident: Identity = getattr(pki, who)
    forger = Peer(acl_daemon.endpoint, _client_tls(pki, ident), terrain=0)
    viewer = Peer(acl_daemon.endpoint, _client_tls(pki, pki.viewer), terrain=0)
    try:
        deadline = time.monotonic() + 20.0
        while viewer.modes < 5:  # positive control: the daemon's own modes do get out
            assert time.monotonic() < deadline, "the viewer never received the daemon's modes"
            acl_daemon.step()
            time.sleep(0.02)
        assert forger.connected()
        _forge_until(forger, acl_daemon, watch, seconds=1.5)
        assert watch.forged() == 0  # no role allows a peer to put on mode or status
        assert len(watch.got) > 0  # while the daemon's own puts kept arriving
    finally:
        forger.close()
        viewer.close()
        watch.close()


def _daemon_with(ident: Identity, pki: PKI) -> tuple[zenoh.Session, ZenohOutputs, str]:
    ep = _tls_endpoint()
    tls = ZenohTLSConfig(ca=str(pki.ca), cert=str(ident.cert), key=str(ident.key))
    session = open_session(ZenohConfig(listen=(ep,), prefix=PREFIX, tls=tls))
    return session, ZenohOutputs(session, PREFIX, PAPER_TERRAINS, ("s0",)), ep


@pytest.mark.parametrize("verify_name", [True, False])
def test_a_daemon_certificate_with_the_wrong_name_is_refused(pki: PKI, verify_name: bool) -> None:
    """Signed by the right CA but issued for exo-other.example: a client checking names refuses it;
    the same client with the check off connects (the control: only the name differs)."""
    session, outputs, ep = _daemon_with(pki.misnamed, pki)
    tls = ZenohTLSConfig(
        ca=str(pki.ca), cert=str(pki.viewer.cert), key=str(pki.viewer.key), verify_name=verify_name
    )
    peer = Peer(ep, tls, terrain=0)
    try:
        deadline = time.monotonic() + (20.0 if not verify_name else 1.5)
        tick = 0
        while time.monotonic() < deadline and not (peer.connected() and peer.modes >= 3):
            tick += 1
            outputs.publish_mode(0, 0.9, tick=tick, t_ns=tick)
            time.sleep(0.02)
        if verify_name:
            assert not peer.connected() and peer.modes == 0
        else:
            assert peer.connected() and peer.modes >= 3
    finally:
        peer.close()
        outputs.close()
        session.close()


def test_the_probe_refuses_a_sample_of_the_wrong_encoding() -> None:
    ep = _tls_endpoint().replace("tls/", "tcp/")
    session = open_session(ZenohConfig(listen=(ep,), prefix=PREFIX))
    good = encode_mode(ModeMessage(terrain=1, confidence=0.5, tick=1, model_version=0, t_ns=1))
    probe = ProbeProcess(ep, KEYS.mode, count=3, timeout_s=10.0, encoding=ENCODINGS["mode"])
    try:
        probe.wait_ready()
        time.sleep(0.5)
        for _ in range(3):  # the same bytes, declared as JSON and as text: refused
            session.put(KEYS.mode, good, encoding=zenoh.Encoding.APPLICATION_JSON)
            session.put(KEYS.mode, good, encoding=zenoh.Encoding.TEXT_PLAIN)
            session.put(
                KEYS.mode, good, encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema("exo.mode.v1")
            )
            time.sleep(0.05)
        got = probe.samples()
    finally:
        probe.kill()
        session.close()
    assert len(got) == 3 and all(data == good for _, data in got)
    assert probe.refused == 6, probe.stderr_text


def test_encoding_ok_matches_the_protocol() -> None:
    assert encoding_ok("application/octet-stream;exo.mode.v1", "mode")
    assert not encoding_ok("application/octet-stream;exo.probs.v1", "mode")
    assert not encoding_ok("application/json", "mode")
    assert encoding_ok("application/json", "status")
    assert not encoding_ok("zenoh/bytes", "status")
