"""``python -m exo_daemon.dashboard``: the same as ``exo-dashboard``."""

from . import main

raise SystemExit(main())
