"""``exo-dashboard``: a view of a running daemon over Zenoh, in a terminal or (``--web``) in a browser.

Shows the current terrain and confidence, the terrain probabilities, GVF predictions against the actual
signals, loop timing, faults and learning progress, and whether the daemon's liveliness token is alive.
``--seconds N`` / ``--once`` print one plain-text frame and exit (for scripts and tests); otherwise the
screen is redrawn with ANSI escapes until Ctrl-C. ``--web`` serves the same view as a live page instead
(:mod:`exo_daemon.dashboard.web`). The session connects only where told, with multicast scouting off
(docs/method.md §9). Frames are rendered by the pure :func:`render`. Samples whose encoding is not the one
docs/protocol.md gives for their key are refused and counted, like undecodable ones.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from ..config import ConfigError, ZenohConfig
from ..config.schema import ZenohTLSConfig
from ..zenoh_link.session import ZenohLinkError, open_session
from .client import DashboardClient as DashboardClient
from .client import DashboardState as DashboardState
from .client import render as render


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog="exo-dashboard",
        description="Terminal view of an exo-daemon over Zenoh; with --web, a live web page instead.",
    )
    ap.add_argument("--connect", action="append", required=True, help="endpoint, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--prefix", default="exo", help="the daemon's key prefix (default: exo)")
    ap.add_argument("--mode", choices=("peer", "client"), default="peer", help="Zenoh session mode")
    group = ap.add_mutually_exclusive_group()
    group.add_argument(
        "--seconds", type=float, help="listen N seconds, print one plain-text frame, exit (--web: serve N s)"
    )
    group.add_argument("--once", action="store_true", help="print one frame as soon as a mode arrives")
    ap.add_argument("--timeout", type=float, default=10.0, help="--once: give up after N seconds")
    ap.add_argument("--refresh", type=float, default=5.0, help="interactive redraws per second")
    ap.add_argument(
        "--tls-ca", default="", help="TLS: the CA certificate (PEM) of a daemon on tls/ endpoints"
    )
    ap.add_argument("--tls-cert", default="", help="TLS: this dashboard's certificate (PEM), for mutual TLS")
    ap.add_argument("--tls-key", default="", help="TLS: this dashboard's private key (PEM), for mutual TLS")
    ap.add_argument(
        "--web",
        action="store_true",
        help="serve a live web page (HTTP + WebSocket) instead of the terminal view",
    )
    ap.add_argument(
        "--listen",
        default="127.0.0.1:8080",
        metavar="HOST:PORT",
        help="--web: where the page is served (default 127.0.0.1:8080; port 0 picks a free one)",
    )
    args = ap.parse_args(argv)
    if args.web and args.once:
        ap.error("--once prints a terminal frame; it cannot be combined with --web")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Exit codes: 0 a mode was seen, 1 none was seen (plain-text modes), 2 bad arguments or no session."""
    args = _parse(argv)
    if args.web:
        from .web import parse_listen

        try:
            parse_listen(args.listen)
        except ValueError as err:
            print(f"exo-dashboard: {err}", file=sys.stderr)
            return 2
    try:
        tls = ZenohTLSConfig(ca=args.tls_ca, cert=args.tls_cert, key=args.tls_key, mtls=bool(args.tls_cert))
        cfg = ZenohConfig(mode=args.mode, connect=tuple(args.connect), prefix=args.prefix, tls=tls)
        session = open_session(cfg)
    except ConfigError as err:
        print(f"exo-dashboard: --tls-{err.path}: {err.detail}", file=sys.stderr)
        return 2
    except (ZenohLinkError, ValueError) as err:
        print(f"exo-dashboard: {err}", file=sys.stderr)
        return 2
    if args.web:
        from .web import serve

        try:
            return serve(session, args.prefix, args.listen, seconds=args.seconds)
        finally:
            session.close()
    client = DashboardClient(session, args.prefix)
    try:
        if args.seconds is not None or args.once:
            end = time.monotonic() + (args.seconds if args.seconds is not None else args.timeout)
            while time.monotonic() < end:
                client.refresh_info(timeout_s=0.5)
                if args.once and client.state.mode is not None:
                    break
                time.sleep(0.05)
            client.refresh_info(timeout_s=0.5)
            sys.stdout.write(client.frame())
            return 0 if client.state.mode is not None else 1
        while True:
            client.refresh_info(timeout_s=0.2)
            sys.stdout.write("\x1b[H\x1b[2J" + client.frame())
            sys.stdout.flush()
            time.sleep(1.0 / max(args.refresh, 0.1))
    except KeyboardInterrupt:
        return 0
    finally:
        client.close()
        session.close()
