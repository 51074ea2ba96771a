"""The config objects: frozen dataclasses, one per YAML section, validated by :mod:`.loader`.

Defaults are the seed paper's parameters (docs/method.md §1–§5). The montage (which signals, their units and
physical ranges) is data: the packaged ``default.yaml`` holds the paper's 30-signal montage and
``hugadb_*.yaml`` hold HuGaDB's.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from .loader import ConfigError, check_file_safety

SIGNAL_KINDS = ("emg", "insole", "goniometer", "accelerometer", "gyroscope", "other")
PAPER_TERRAINS = ("even_ground", "uneven_ground", "stairs_up", "stairs_down", "ramp_up", "ramp_down", "turn")


def _unique(names: tuple[str, ...], key: str) -> None:
    seen: set[str] = set()
    for i, n in enumerate(names):
        if n in seen:
            raise ConfigError(f"{key}[{i}]", f"duplicate name {n!r}; names must be unique")
        seen.add(n)


@dataclass(frozen=True, slots=True)
class SignalSpec:
    """One sensor channel of the montage: its physical range maps linearly onto [0, 1] (paper §Methods)."""

    name: str
    kind: str = field(metadata={"choices": SIGNAL_KINDS})
    unit: str
    min: float
    max: float

    def __post_init__(self) -> None:
        if not self.max > self.min:
            raise ConfigError("max", f"must be greater than min ({self.min}); got {self.max}")


@dataclass(frozen=True, slots=True)
class MontageConfig:
    """The signals that form the state, in state-vector order."""

    name: str = "paper30"
    signals: tuple[SignalSpec, ...] = field(default=(), metadata={"min_len": 1})

    def __post_init__(self) -> None:
        _unique(tuple(s.name for s in self.signals), "signals")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.signals)


@dataclass(frozen=True, slots=True)
class SKCConfig:
    """Selective Kanerva coding (paper Algorithm 1): K prototypes, nested active sets c_1 > c_2 > ..."""

    prototypes: int = field(default=5000, metadata={"range": (1, 1_000_000)})
    active: tuple[int, ...] = field(default=(500, 100, 25), metadata={"min_len": 1})
    seed: int = field(default=0, metadata={"range": (0, None)})

    def __post_init__(self) -> None:
        for i, c in enumerate(self.active):
            if not 1 <= c <= self.prototypes:
                raise ConfigError(f"active[{i}]", f"must be in [1, prototypes={self.prototypes}]; got {c}")
            if i and c >= self.active[i - 1]:
                raise ConfigError(f"active[{i}]", "levels must strictly decrease (coarse to fine)")


@dataclass(frozen=True, slots=True)
class GVFGroup:
    """GVFs sharing (γ, λ, α) share one eligibility trace (docs/method.md §3).

    ``alpha`` is the step size normalised by the number of active features: the effective TOTD step is
    ``alpha / sum(active)``, so ``alpha = 0.1`` moves a prediction 10 % of the TD error per step.
    """

    gamma: float = field(default=0.94, metadata={"range": (0.0, 1.0), "open_hi": True})
    lambda_: float = field(default=0.5, metadata={"key": "lambda", "range": (0.0, 1.0)})
    alpha: float = field(default=0.1, metadata={"range": (0.0, 1.0), "open_lo": True})


@dataclass(frozen=True, slots=True)
class GVFConfig:
    """One GVF per signal and group, cumulant = that signal (normalised)."""

    groups: tuple[GVFGroup, ...] = field(default=(GVFGroup(),), metadata={"min_len": 1})
    dtype: Literal["float32", "float64"] = "float32"  # weights and traces (exo_daemon.gvf.bank)


@dataclass(frozen=True, slots=True)
class PolicyConfig:
    """The terrain policy net (paper Fig. 1c). ``encoder`` are the decreasing-size encoding layers.

    ``windows``: the windows, in ticks, of the windowed kinds' features (docs/method.md §4).
    ``members``: the deployed net is an ensemble of this many nets of its kind, trained from different
    seeds; it decides on the mean of their probabilities. Untrained, every member learns from every
    labelled tick; started from a model, one member per labelled tick, in turn (docs/method.md §4).
    1 is a single net.
    ``init``: a model file made by ``exo-daemon train`` to start from (``packaged:NAME`` for a shipped
    one); empty starts untrained. A model trained on simulated participants is refused unless
    ``init_allow_simulated`` is set, so it never drives real sensors by default (docs/models.md).
    """

    net: Literal["control", "input_gvf", "latent_gvf", "multiscale_gvf", "windowed_latent_gvf"] = (
        "windowed_latent_gvf"
    )
    encoder: tuple[int, ...] = field(default=(64, 32), metadata={"min_len": 1})
    head: tuple[int, ...] = (32,)
    seed: int = field(default=0, metadata={"range": (0, None)})
    windows: tuple[int, ...] = field(default=(3, 10, 33, 66), metadata={"min_len": 1})
    members: int = field(default=3, metadata={"range": (1, 8)})
    init: str = ""
    init_allow_simulated: bool = False

    def __post_init__(self) -> None:
        for i, n in enumerate(self.encoder):
            if n < 1:
                raise ConfigError(f"encoder[{i}]", f"layer size must be >= 1; got {n}")
            if i and n >= self.encoder[i - 1]:  # paper §Methods: "decreasing-size encoding layers"
                raise ConfigError(f"encoder[{i}]", f"sizes must strictly decrease; got {list(self.encoder)}")
        for i, n in enumerate(self.head):
            if n < 1:
                raise ConfigError(f"head[{i}]", f"layer size must be >= 1; got {n}")
        for i, n in enumerate(self.windows):
            if not 1 <= n <= 10_000:
                raise ConfigError(f"windows[{i}]", f"a window is 1 to 10000 ticks; got {n}")


@dataclass(frozen=True, slots=True)
class LearnerConfig:
    """CLEAR-style continual learning (Rolnick et al. 2019): recent + reservoir-replayed samples.

    ``requantize_every`` / ``calibration_samples``: the deployed int8 net is rebuilt from the float net
    every ``requantize_every`` Adam updates, on the last calibration, and each rebuild also advances a
    running recalibration on ``calibration_samples`` replay rows by one step of at most
    ``policy.ensemble.CALIBRATION_CHUNK`` rows of one pass, swapped in when it finishes (docs/method.md §4). So
    no tick pays for a whole pass over the rows. Between rebuilds the int8 net lags the float net it was
    built from; how much that costs for each interval: docs/results/selection.md, "The int8 rebuild
    interval". The chunk is no config key: a key here would change the learner digest every shipped
    model is checked against (exo_daemon/model.py).

    ``fixed_layers``: when the pipeline starts from a trained model (``policy.init``, ``--init``, the lopo
    ``adapted`` pass), its nets' first ``fixed_layers`` linear layers keep the model's weights and only
    the later ones learn from the user's selections; a net that starts untrained learns every layer
    (docs/method.md §5). Such a net's builds advance the running recalibration on every
    ``fixed_recalibrate_every``-th build only (the CPU budget of docs/method.md §4).
    """

    buffer_capacity: int = field(default=1000, metadata={"range": (1, 10_000_000)})
    batch_recent: int = field(default=16, metadata={"range": (1, 4096)})
    batch_replay: int = field(default=16, metadata={"range": (0, 4096)})
    lr: float = field(default=0.001, metadata={"range": (0.0, 1.0), "open_lo": True})
    seed: int = field(default=0, metadata={"range": (0, None)})
    requantize_every: int = field(default=2, metadata={"range": (1, None)})
    calibration_samples: int = field(default=1000, metadata={"range": (1, None)})
    fixed_layers: int = field(default=1, metadata={"range": (0, None)})
    fixed_recalibrate_every: int = field(default=4, metadata={"range": (1, None)})


@dataclass(frozen=True, slots=True)
class LoopConfig:
    """The fixed-rate control loop; real-time set-up is optional and degrades (docs/method.md §8)."""

    rate_hz: float = field(default=33.0, metadata={"range": (0.0, 1000.0), "open_lo": True})
    spin_s: float = field(default=0.0002, metadata={"range": (0.0, 0.01)})  # busy-wait before a deadline
    prepare_s: float = field(default=0.003, metadata={"range": (0.0, 0.01)})  # take frames in before it
    warm_up: bool = True  # then re-run the tick's pure inference stages on the last inputs (caches)
    warm_up_passes: int = field(default=2, metadata={"range": (1, 8)})  # that many times (docs/method.md §9)
    cpu_affinity: tuple[int, ...] = ()  # empty: leave the affinity alone
    fifo_priority: int | None = field(default=None, metadata={"range": (1, 99)})  # None: normal scheduler


@dataclass(frozen=True, slots=True)
class CheckpointConfig:
    """Crash-safe checkpoints; ``directory`` empty means ``$STATE_DIRECTORY`` (systemd StateDirectory=)."""

    directory: str = ""
    keep: int = field(default=2, metadata={"range": (2, 100)})
    interval_s: float = field(default=60.0, metadata={"range": (1.0, None)})


@dataclass(frozen=True, slots=True)
class RecordingConfig:
    """The session recorder (docs/recording.md): MCAP files written off the loop thread, rotated by size
    and time, the oldest removed above the quota. ``directory`` empty: ``$STATE_DIRECTORY/recordings``."""

    enabled: bool = False
    directory: str = ""
    queue_size: int = field(default=256, metadata={"range": (1, 100_000)})  # ticks waiting for the writer
    rotate_mb: float = field(default=256.0, metadata={"range": (0.01, None)})  # a new file past this size
    rotate_s: float = field(default=3600.0, metadata={"range": (1.0, None)})  # or past this age
    quota_mb: float = field(default=4096.0, metadata={"range": (0.01, None)})  # oldest files removed above

    def __post_init__(self) -> None:
        if self.quota_mb < self.rotate_mb:
            raise ConfigError(
                "quota_mb", f"must be at least rotate_mb ({self.rotate_mb}); got {self.quota_mb}"
            )


@dataclass(frozen=True, slots=True)
class CANConfig:
    """Any python-can interface; the DBC file is the contract with the sensor firmware."""

    interface: str = "virtual"
    channel: str = "exo"
    bitrate: int = field(default=1_000_000, metadata={"range": (10_000, 8_000_000)})
    dbc: str = ""  # empty: the packaged DBC


def _check_tls_file(value: str, key: str, *, secret: bool = False) -> None:
    p = Path(value)
    if not p.is_absolute():
        raise ConfigError(key, f"must be an absolute path; got {value!r}")
    try:
        st = p.stat()
    except OSError as err:
        raise ConfigError(key, f"cannot use {p}: {err.strerror or err}") from None
    check_file_safety(p, st, key, secret=secret)
    if not os.access(p, os.R_OK):
        raise ConfigError(key, f"{p} is not readable by this process (uid {os.geteuid()})")


@dataclass(frozen=True, slots=True)
class ZenohTLSConfig:
    """Zenoh TLS (docs/security.md): ``ca`` empty means plain TCP. PEM files, absolute paths, checked
    at load time (exist, readable, writable by nobody else; ``key`` not world-readable).

    ``cert``/``key`` are this daemon's identity, used when listening and when connecting. ``mtls``
    makes every peer show a certificate signed by ``ca`` (its common name is what ``acl`` matches).
    """

    ca: str = ""
    cert: str = ""
    key: str = ""
    mtls: bool = True
    verify_name: bool = True  # connecting: the server certificate must name the host (SAN)

    @property
    def enabled(self) -> bool:
        return bool(self.ca)

    def __post_init__(self) -> None:
        if not self.ca and (self.cert or self.key):
            raise ConfigError("ca", "cert/key are set but ca is empty: TLS needs the CA certificate")
        if bool(self.cert) != bool(self.key):
            missing = "key" if self.cert else "cert"
            raise ConfigError(missing, "cert and key go together: set both or neither")
        if self.ca and self.mtls and not self.cert:
            raise ConfigError("cert", "mtls is on: this daemon needs its own cert and key")
        for key, value in (("ca", self.ca), ("cert", self.cert)):
            if value:
                _check_tls_file(value, key)
        if self.key:
            _check_tls_file(self.key, "key", secret=True)


@dataclass(frozen=True, slots=True)
class ZenohACLConfig:
    """Zenoh access control by certificate common name (needs TLS with mtls); everything else is denied.

    ``label_publishers`` may put ``<prefix>/terrain/label``; ``mode_subscribers`` may subscribe to the
    daemon's outputs (mode, probs, predictions, status), query it and watch its liveliness token.
    """

    enabled: bool = False
    label_publishers: tuple[str, ...] = ()
    mode_subscribers: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for key in ("label_publishers", "mode_subscribers"):
            names: tuple[str, ...] = getattr(self, key)
            for i, n in enumerate(names):
                if not n.strip():
                    raise ConfigError(f"{key}[{i}]", "a certificate common name cannot be empty")
            _unique(names, key)


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    """Zenoh session and key prefix. Multicast scouting is off unless asked for."""

    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    prefix: str = "exo"
    label_rate_hz: float = field(default=5.0, metadata={"range": (0.0, 1000.0), "open_lo": True})
    label_queue: int = field(default=32, metadata={"range": (1, 10_000)})
    tls: ZenohTLSConfig = field(default_factory=ZenohTLSConfig)
    acl: ZenohACLConfig = field(default_factory=ZenohACLConfig)

    def __post_init__(self) -> None:
        p = self.prefix
        if not p or p[0] == "/" or p[-1] == "/" or "//" in p or set("*$?#") & set(p):
            raise ConfigError("prefix", f"must be a plain key like 'exo' or 'lab/exo1'; got {p!r}")
        if self.tls.enabled:  # a plain endpoint next to TLS ones would bypass the certificates
            for key in ("listen", "connect"):
                for i, ep in enumerate(getattr(self, key)):
                    if not ep.startswith("tls/"):
                        raise ConfigError(
                            f"{key}[{i}]", f"TLS is configured: endpoints must be tls/...; got {ep!r}"
                        )
            if self.listen and not self.tls.cert:
                raise ConfigError("tls.cert", "listening on tls/ endpoints needs this daemon's cert and key")
        if self.acl.enabled and not (self.tls.enabled and self.tls.mtls):
            raise ConfigError(
                "acl.enabled", "access control matches certificate common names: needs tls with mtls"
            )


@dataclass(frozen=True, slots=True)
class TrainingConfig:
    """``exo-daemon train``'s offline optimizer (docs/models.md); chosen on development participants.

    AdamW with a one-cycle schedule peaking at 3 × ``lr``, dropout after every hidden layer, Gaussian
    noise on the standardized input, label smoothing; ``augment`` virtual-wearer copies of each
    recording (inertial triplets rotated, EMG/insole gains, goniometer offsets).
    """

    epochs: int = field(default=5, metadata={"range": (1, 10_000)})
    batch: int = field(default=256, metadata={"range": (1, 1_000_000)})
    lr: float = field(default=1e-3, metadata={"range": (0.0, 1.0), "open_lo": True})
    weight_decay: float = field(default=1e-2, metadata={"range": (0.0, 10.0)})
    dropout: float = field(default=0.3, metadata={"range": (0.0, 1.0), "open_hi": True})
    noise: float = field(default=0.5, metadata={"range": (0.0, 100.0)})
    label_smoothing: float = field(default=0.1, metadata={"range": (0.0, 1.0), "open_hi": True})
    class_balance: float = field(default=0.0, metadata={"range": (0.0, 1.0)})
    augment: int = field(default=2, metadata={"range": (0, 100)})
    rotate_deg: float = field(default=15.0, metadata={"range": (0.0, 180.0)})
    gain_sd: float = field(default=0.2, metadata={"range": (0.0, 5.0)})
    offset_deg: float = field(default=2.0, metadata={"range": (0.0, 90.0)})


@dataclass(frozen=True, slots=True)
class DecisionConfig:
    """Terrain gate (:mod:`exo_daemon.decision.gate`): switch after ``switch_ticks`` confident ticks, then dwell,
    at a foot contact (``at_contact``, at most ``contact_wait_s`` late); manual overrides."""

    confidence_threshold: float = field(default=0.5, metadata={"range": (0.0, 1.0)})
    switch_ticks: int = field(default=3, metadata={"range": (1, 100_000)})
    min_dwell_s: float = field(default=0.5, metadata={"range": (0.0, 3600.0)})
    at_contact: bool = True
    contact_wait_s: float = field(default=0.5, metadata={"range": (0.0, 60.0)})
    stepless_at_once: bool = True
    manual_window_s: float = field(default=0.1, metadata={"range": (0.0, 60.0)})  # max age of a fresh pick
    manual_hold_s: float = field(default=2.5, metadata={"range": (0.0, 3600.0)})


FAULT_CODES = (
    "CHANNEL_MISSING",
    "CHANNEL_STALE",
    "VALUE_NAN",
    "VALUE_OUT_OF_RANGE",
    "CAN_BUS_OFF",
    "CAN_BUS_ERROR",
    "CAN_COUNTER_ERRORS",
    "CAN_FRAME_ERRORS",
    "CAN_RX_OVERRUN",
    "CAN_NODE_RESET",
    "DEADLINE_MISSES",
    "MODEL_UNTRAINED",
    "CHECKPOINT_RESTORE_FAILED",
    "POLICY_OUTPUT_INVALID",
    "MANUAL_SELECTION_INVALID",
)


@dataclass(frozen=True, slots=True)
class FaultRecovery:
    """A per-fault clear time overriding ``safety.recovery_s``."""

    code: str = field(metadata={"choices": FAULT_CODES})
    recovery_s: float = field(metadata={"range": (0.0, 3600.0)})


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    """Named fault checks (docs/method.md §8, as opensourceleg's SafetyManager); any fault publishes ``safe_mode``.

    ``safe_mode`` empty means the first of ``terrains``. Rate checks count events over ``rate_window_s``
    and fault when the count exceeds their ``max_*``. ``stuck_s`` 0 turns the stuck-value check off.
    """

    safe_mode: str = ""
    recovery_s: float = field(default=1.0, metadata={"range": (0.0, 3600.0)})
    recovery: tuple[FaultRecovery, ...] = ()
    disabled: tuple[str, ...] = ()
    max_age_s: float = field(default=0.1, metadata={"range": (0.0, 60.0), "open_lo": True})
    stuck_s: float = field(default=2.0, metadata={"range": (0.0, 3600.0)})
    range_margin: float = field(default=0.0, metadata={"range": (0.0, 1.0)})  # fraction of max − min
    rate_window_s: float = field(default=1.0, metadata={"range": (0.0, 3600.0), "open_lo": True})
    max_counter_errors: int = field(default=3, metadata={"range": (0, None)})
    max_frame_errors: int = field(default=0, metadata={"range": (0, None)})
    max_error_frames: int = field(default=3, metadata={"range": (0, None)})
    max_dropped_rx: int = field(default=0, metadata={"range": (0, None)})
    max_out_of_range: int = field(default=0, metadata={"range": (0, None)})
    bus_passive_is_fault: bool = True
    max_deadline_misses: int = field(default=3, metadata={"range": (1, None)})  # in a row
    min_learner_updates: int = field(default=500, metadata={"range": (0, None)})
    min_model_version: int = field(default=1, metadata={"range": (0, None)})

    def __post_init__(self) -> None:
        for i, code in enumerate(self.disabled):
            if code not in FAULT_CODES:
                raise ConfigError(
                    f"disabled[{i}]", f"unknown fault code {code!r}; known: {', '.join(FAULT_CODES)}"
                )
        _unique(tuple(r.code for r in self.recovery), "recovery")


@dataclass(frozen=True, slots=True)
class Config:
    """The whole daemon configuration."""

    montage: MontageConfig = field(default_factory=MontageConfig)
    terrains: tuple[str, ...] = field(default=PAPER_TERRAINS, metadata={"min_len": 2})
    skc: SKCConfig = field(default_factory=SKCConfig)
    gvf: GVFConfig = field(default_factory=GVFConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    can: CANConfig = field(default_factory=CANConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    decision: DecisionConfig = field(default_factory=DecisionConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def __post_init__(self) -> None:
        if not self.montage.signals:
            raise ConfigError("montage.signals", "at least one signal is required")
        _unique(self.terrains, "terrains")
        if self.safety.safe_mode and self.safety.safe_mode not in self.terrains:
            raise ConfigError(
                "safety.safe_mode",
                f"{self.safety.safe_mode!r} is not one of terrains: {', '.join(self.terrains)}",
            )
