"""The Zenoh session from the YAML ``zenoh`` section (docs/method.md §9: multicast scouting off by default).

Only the endpoints the config names are used: an empty ``listen`` list means the session listens
nowhere (Zenoh's own default would listen on every interface), and without multicast scouting peers
are found only through ``connect``.
"""

from __future__ import annotations

import json
import socket

import zenoh

from ..config import ZenohConfig
from .security import security_settings


class ZenohLinkError(RuntimeError):
    """The Zenoh session cannot be configured or opened; the message says which setting is at fault."""


def zenoh_config(cfg: ZenohConfig) -> zenoh.Config:
    """A ``zenoh.Config`` holding exactly our mode, endpoints, scouting flag, TLS and ACL."""
    zc = zenoh.Config()
    settings = {
        "mode": cfg.mode,
        "listen/endpoints": list(cfg.listen),
        "connect/endpoints": list(cfg.connect),
        "scouting/multicast/enabled": cfg.multicast_scouting,
        **security_settings(cfg),  # TLS / mTLS and access control (docs/security.md)
    }
    for key, value in settings.items():
        try:
            zc.insert_json5(key, json.dumps(value))
        except zenoh.ZError as err:
            raise ZenohLinkError(f"zenoh.{key.split('/')[0]}: invalid value {value!r}: {err}") from None
    return zc


def open_session(cfg: ZenohConfig) -> zenoh.Session:
    """Open a session as configured; a failure (bad endpoint, port in use, client with no router) is a
    :class:`ZenohLinkError`."""
    zc = zenoh_config(cfg)
    try:
        return zenoh.open(zc)
    except zenoh.ZError as err:
        where = f"listen={list(cfg.listen)} connect={list(cfg.connect)}"
        raise ZenohLinkError(f"cannot open the Zenoh session (mode={cfg.mode}, {where}): {err}") from None


def loopback_endpoint() -> str:
    """``tcp/127.0.0.1:<a free port>`` for tests, benchmarks and demos."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"
