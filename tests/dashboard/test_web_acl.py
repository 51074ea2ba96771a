"""Label buttons against a daemon with access control (docs/security.md): over mutual TLS, a dashboard
whose certificate names a label publisher gets its selection accepted; one that may only watch is told,
visibly, that the daemon does not take labels from it, and the daemon indeed receives nothing."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest
from security.conftest import PKI, Identity, pki  # noqa: F401  (the throwaway PKI fixture)

from exo_daemon.config import PAPER_TERRAINS, ZenohACLConfig, ZenohConfig, ZenohTLSConfig
from exo_daemon.dashboard.web import WebHub
from exo_daemon.zenoh_link.publisher import ZenohOutputs
from exo_daemon.zenoh_link.session import open_session

from .conftest import wait_until

PREFIX = "webacl"


def _tls_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tls/127.0.0.1:{s.getsockname()[1]}"


@pytest.fixture(scope="module")
def acl_daemon(pki: PKI) -> Iterator[tuple[str, ZenohOutputs]]:  # noqa: F811
    ep = _tls_endpoint()
    tls = ZenohTLSConfig(ca=str(pki.ca), cert=str(pki.daemon.cert), key=str(pki.daemon.key))
    acl = ZenohACLConfig(
        enabled=True, label_publishers=(pki.labeler.cn,), mode_subscribers=(pki.labeler.cn, pki.viewer.cn)
    )
    session = open_session(ZenohConfig(listen=(ep,), prefix=PREFIX, tls=tls, acl=acl))
    outputs = ZenohOutputs(session, PREFIX, PAPER_TERRAINS, ("s0",), health=lambda: {"faults": []})
    yield ep, outputs
    outputs.close()
    session.close()


def _hub(pki: PKI, endpoint: str, who: Identity) -> tuple[WebHub, object]:  # noqa: F811
    tls = ZenohTLSConfig(ca=str(pki.ca), cert=str(who.cert), key=str(who.key))
    session = open_session(ZenohConfig(connect=(endpoint,), prefix=PREFIX, tls=tls))
    hub = WebHub(session, PREFIX)
    hub.start()
    wait_until(lambda: hub.state.alive and hub.state.terrains, f"{who.cn}: the token and the info answer")
    return hub, session


def test_labels_from_a_label_publisher_are_taken_and_a_viewer_is_told_it_may_not(
    pki: PKI,  # noqa: F811
    acl_daemon: tuple[str, ZenohOutputs],
) -> None:
    endpoint, outputs = acl_daemon
    labeler, s1 = _hub(pki, endpoint, pki.labeler)
    viewer, s2 = _hub(pki, endpoint, pki.viewer)
    try:
        accepted = labeler.send_label("stairs_up")  # the positive control, on the same daemon
        assert accepted["ok"] is True and accepted["text"] == "accepted by the daemon", accepted
        refused = viewer.send_label("stairs_down")
        assert refused["ok"] is False and "access control" in refused["text"], refused
        assert outputs.poll_labels() == [PAPER_TERRAINS.index("stairs_up")]  # nothing from the viewer
    finally:
        for hub, session in ((labeler, s1), (viewer, s2)):
            hub.close()
            session.close()  # type: ignore[attr-defined]
