"""The Zenoh session from the YAML ``zenoh`` section (docs/method.md §9: multicast scouting off by default).

Only the endpoints the config names are used: an empty ``listen`` list means the session listens
nowhere (Zenoh's own default would listen on every interface), and without multicast scouting peers
are found only through ``connect``.
"""

from __future__ import annotations

import json
import re
import socket

import zenoh

from ..config import ZenohConfig
from .security import security_settings


class ZenohLinkError(RuntimeError):
    """The Zenoh session cannot be configured or opened; the message says which setting is at fault."""


#: Zenoh's link protocols whose address is ``host:port``; ``unixsock-stream/PATH`` takes a socket path.
IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
PATH_PROTOCOLS = ("unixsock-stream",)
_EXAMPLE = "expected <protocol>/<host>:<port>, e.g. tcp/127.0.0.1:7447"


def check_endpoint(endpoint: str, role: str = "connect") -> str:
    """``endpoint`` if it is a Zenoh endpoint this link can use (``role``: ``listen`` or ``connect``);
    else a :class:`ZenohLinkError` naming it and what is wrong, in one line.

    Zenoh's form is ``<protocol>/<address>[?<metadata>][#<config>]``; for the IP protocols the address is
    ``host:port`` (an IPv6 host in brackets), port 1–65535, or 0 for any free port when listening.
    """

    def bad(why: str) -> ZenohLinkError:
        return ZenohLinkError(f"zenoh.{role}: endpoint {endpoint!r}: {why}; {_EXAMPLE}")

    proto, slash, rest = endpoint.partition("/")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if not slash or not proto or not address:
        raise bad("not of the form <protocol>/<address>")
    if proto in PATH_PROTOCOLS:
        return endpoint
    if proto not in IP_PROTOCOLS:
        raise bad(f"unknown protocol {proto!r} (known: {', '.join(IP_PROTOCOLS + PATH_PROTOCOLS)})")
    host, colon, port = address.rpartition(":")
    if not colon or not host or host in ("[", "[]"):
        raise bad("the address needs a host and a port")
    if not port.isdigit() or not (0 if role == "listen" else 1) <= int(port) <= 65535:
        lowest = "0 (any free port)" if role == "listen" else "1"
        raise bad(f"port {port!r} is not a number from {lowest} to 65535")
    return endpoint


def zenoh_error_text(err: BaseException) -> str:
    """Zenoh's error without its Rust debug wrapping (``Json5Err(Message { msg: … })``, ``at /…/x.rs:N``)."""
    text = str(err)
    found = re.search(r'msg: "((?:[^"\\]|\\.)*)"', text)
    if found:
        text = found[1]
    text = re.sub(r"\s+at\s+\S+\.rs:\d+\.?", "", text)
    return " ".join(text.split()).rstrip(".") or type(err).__name__


def zenoh_config(cfg: ZenohConfig) -> zenoh.Config:
    """A ``zenoh.Config`` holding exactly our mode, endpoints (checked: :func:`check_endpoint`), scouting
    flag, TLS and ACL."""
    for role in ("listen", "connect"):
        for endpoint in getattr(cfg, role):
            check_endpoint(endpoint, role)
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
            raise ZenohLinkError(
                f"zenoh.{key.split('/')[0]}: invalid value {value!r}: {zenoh_error_text(err)}"
            ) from None
    return zc


def open_session(cfg: ZenohConfig) -> zenoh.Session:
    """Open a session as configured; a failure (bad endpoint, port in use, client with no router) is a
    :class:`ZenohLinkError`."""
    zc = zenoh_config(cfg)
    try:
        return zenoh.open(zc)
    except zenoh.ZError as err:
        where = f"listen={list(cfg.listen)} connect={list(cfg.connect)}"
        raise ZenohLinkError(
            f"cannot open the Zenoh session (mode={cfg.mode}, {where}): {zenoh_error_text(err)}"
        ) from None


def loopback_endpoint() -> str:
    """``tcp/127.0.0.1:<a free port>`` for tests, benchmarks and demos."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"
