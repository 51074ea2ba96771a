# exo-daemon default configuration: the seed paper's parameters and its 30-signal montage.
# Every key is optional; what is left out takes these values. `exo-daemon check-config FILE` validates.
montage:
  name: paper30
  signals:
    # 12 EMG envelopes (10-450 Hz band-pass, rectified, RMS over the 30.3 ms tick on the node)
    - {name: emg_l_ta, kind: emg, unit: uV, min: 0.0, max: 1000.0}  # tibialis anterior
    - {name: emg_l_gm, kind: emg, unit: uV, min: 0.0, max: 1000.0}  # gastrocnemius medialis
    - {name: emg_l_sol, kind: emg, unit: uV, min: 0.0, max: 1000.0}  # soleus
    - {name: emg_l_vl, kind: emg, unit: uV, min: 0.0, max: 1000.0}  # vastus lateralis
    - {name: emg_l_rf, kind: emg, unit: uV, min: 0.0, max: 1000.0}  # rectus femoris
    - {name: emg_l_bf, kind: emg, unit: uV, min: 0.0, max: 1000.0}  # biceps femoris
    - {name: emg_r_ta, kind: emg, unit: uV, min: 0.0, max: 1000.0}  # tibialis anterior
    - {name: emg_r_gm, kind: emg, unit: uV, min: 0.0, max: 1000.0}  # gastrocnemius medialis
    - {name: emg_r_sol, kind: emg, unit: uV, min: 0.0, max: 1000.0}  # soleus
    - {name: emg_r_vl, kind: emg, unit: uV, min: 0.0, max: 1000.0}  # vastus lateralis
    - {name: emg_r_rf, kind: emg, unit: uV, min: 0.0, max: 1000.0}  # rectus femoris
    - {name: emg_r_bf, kind: emg, unit: uV, min: 0.0, max: 1000.0}  # biceps femoris
    # 16 insole pressure zones, 8 per foot
    - {name: insole_l_hallux, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_l_toes, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_l_met1, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_l_met3, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_l_met5, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_l_midfoot, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_l_heel_med, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_l_heel_lat, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_r_hallux, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_r_toes, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_r_met1, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_r_met3, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_r_met5, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_r_midfoot, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_r_heel_med, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    - {name: insole_r_heel_lat, kind: insole, unit: kPa, min: 0.0, max: 400.0}
    # 2 knee goniometers (2nd-order 5 Hz low-pass on the node); flexion positive
    - {name: knee_l, kind: goniometer, unit: deg, min: -10.0, max: 120.0}
    - {name: knee_r, kind: goniometer, unit: deg, min: -10.0, max: 120.0}
terrains: [even_ground, uneven_ground, stairs_up, stairs_down, ramp_up, ramp_down, turn]
skc:
  prototypes: 5000        # K, drawn uniformly in the unit cube, fixed
  active: [500, 100, 25]  # nested nearest-prototype levels (Algorithm 1)
  seed: 0
gvf:
  groups:
    # gamma 0.94: 1/(1-gamma) ~ 17 steps ~ 0.5 s at 33 Hz. alpha is divided by the active-feature count.
    - {gamma: 0.94, lambda: 0.5, alpha: 0.1}
  dtype: float32          # weights and traces; float64 is the exact reference (twice the time)
policy:
  net: windowed_latent_gvf  # the deployed net (docs/method.md §4); the paper's: control | input_gvf | latent_gvf
  windows: [3, 10, 33, 66]  # ticks (90 ms, 300 ms, 1 s, 2 s) of the windowed features (docs/method.md §4)
  members: 3              # the deployed net as an ensemble of three, from different seeds (docs/method.md §4); 1: one net
  init: ""                # a model from `exo-daemon train` (docs/models.md); empty: start untrained
  init_allow_simulated: false  # true: accept a model trained on simulated participants (docs/models.md)
  encoder: [64, 32]       # decreasing-size encoding layers
  head: [32]
  seed: 0
learner:
  buffer_capacity: 1000   # reservoir replay (CLEAR)
  batch_recent: 16
  batch_replay: 16
  lr: 0.001               # Adam
  seed: 0
  requantize_every: 2     # updates between int8 re-quantizations (staleness vs cost: see LearnerConfig)
  calibration_samples: 1000  # replay rows an int8 recalibration uses (the whole buffer)
  fixed_layers: 1         # started from a model: its first layers keep their weights, the rest personalize
  fixed_recalibrate_every: 4  # then int8 builds between recalibration steps (untrained: every build)
loop:
  rate_hz: 33.0
  spin_s: 0.0002          # busy-wait the last 0.2 ms before each deadline (lower start jitter)
  prepare_s: 0.003        # decode the CAN frames queued so far 3 ms before each deadline (0: at tick start)
  warm_up: true           # then re-run last tick's inference, results discarded: warm caches (docs/method.md §9)
  warm_up_passes: 2       # times the warm-up runs before each tick (a second pass runs much faster than the first)
  cpu_affinity: []        # e.g. [1]: the loop thread alone on CPU 1, every other thread on the rest; empty: unchanged
  fifo_priority: null     # e.g. 50 for SCHED_FIFO; degrades with a log line if refused
checkpoint:
  directory: ""           # empty: $STATE_DIRECTORY (systemd StateDirectory=exo-daemon)
  keep: 2                 # newest files kept (>= 2, so a corrupted latest falls back)
  interval_s: 60.0
recording:                # the session recorder, MCAP (docs/recording.md); --record DIR turns it on
  enabled: false
  directory: ""           # empty: $STATE_DIRECTORY/recordings
  queue_size: 256         # ticks waiting for the writer thread; when full, ticks are dropped and counted
  rotate_mb: 256.0        # a new file past this size
  rotate_s: 3600.0        # or past this age
  quota_mb: 4096.0        # the oldest files are removed while the directory holds more
can:
  interface: virtual
  channel: exo
  bitrate: 1000000
  dbc: ""                 # empty: the packaged DBC
zenoh:
  mode: peer
  listen: []
  connect: []
  multicast_scouting: false
  prefix: exo
  label_rate_hz: 5.0      # labels accepted on <prefix>/terrain/label per second (token bucket)
  label_queue: 32         # bounded label queue; the oldest is dropped (and counted) when full
  tls:                    # docs/security.md; ca empty: plain tcp/ endpoints
    ca: ""                # CA certificate (PEM) that signs every peer; set: all endpoints must be tls/
    cert: ""              # this daemon's certificate (PEM), for listening and connecting
    key: ""               # its private key (PEM); refused if others can read it (chmod 600)
    mtls: true            # peers must present a certificate signed by ca
    verify_name: true     # connecting: the server certificate must name the host (subjectAltName)
  acl:                    # by certificate common name (needs tls + mtls); all else denied
    enabled: false
    label_publishers: []  # may put <prefix>/terrain/label
    mode_subscribers: []  # may subscribe to mode/probs/predictions/status, query, watch <prefix>/alive
decision:                 # terrain gate (exo_daemon.decision.gate)
  confidence_threshold: 0.5  # a tick counts as confident when the policy's top probability reaches this
  switch_ticks: 3         # consecutive confident ticks of the same new terrain before switching
  min_dwell_s: 0.5        # no policy switch sooner than this after the previous switch
  at_contact: true        # a due switch waits for a foot contact (montages with a contact signal)
  contact_wait_s: 0.5     # ...at most this long, then switches anyway (feet at rest, unseen steps)
  stepless_at_once: true  # ...except into or out of a mode without steps (standing, sitting): when due
  manual_window_s: 0.1    # a manual selection at most this old is fresh and applies at once
  manual_hold_s: 2.5      # ...and holds its mode this long (from the selection) against the policy:
                          # two repeats of the user switch's 1 s broadcast and a margin (docs/method.md §7)
safety:                   # named fault checks (exo_daemon.decision.checks); any fault -> safe_mode
  safe_mode: ""           # a terrain name; empty: the first terrain (even_ground here)
  recovery_s: 1.0         # a fault ends once it has been clear this long...
  recovery: []            # ...or per fault, e.g. [{code: DEADLINE_MISSES, recovery_s: 3.0}]
  disabled: []            # fault codes not checked: replay and evaluation only (`exo-daemon run` refuses it)
  max_age_s: 0.1          # CHANNEL_STALE: no valid value for longer than this (about 3 ticks)
  stuck_s: 2.0            # CHANNEL_STALE: value bit-identical for longer than this; 0 = off
  range_margin: 0.0       # VALUE_OUT_OF_RANGE: allowed excess beyond [min, max], fraction of max - min
  rate_window_s: 1.0      # window of the rate checks below (fault when the count exceeds max_*)
  max_counter_errors: 3   # CAN_COUNTER_ERRORS: rolling-counter gaps + duplicates
  max_frame_errors: 0     # CAN_FRAME_ERRORS: checksum + decode errors
  max_error_frames: 3     # CAN_BUS_ERROR: CAN error frames
  max_dropped_rx: 0       # CAN_RX_OVERRUN: frames dropped by the full receive queue
  max_out_of_range: 0     # VALUE_OUT_OF_RANGE: out-of-range values dropped by ingest
  bus_passive_is_fault: true  # CAN_BUS_ERROR while the controller is error-passive
  max_deadline_misses: 3  # DEADLINE_MISSES: this many missed deadlines in a row
  min_learner_updates: 500  # MODEL_UNTRAINED (and CHECKPOINT_RESTORE_FAILED) below this many updates
  min_model_version: 1    # MODEL_UNTRAINED while the deployed int8 net is older than this build
training:                 # exo-daemon train's offline optimizer (docs/models.md); chosen on development participants
  epochs: 5
  batch: 256
  lr: 0.001               # one-cycle schedule, peak 3x
  weight_decay: 0.01      # AdamW
  dropout: 0.3
  noise: 0.5              # SD of Gaussian noise on the standardized input
  label_smoothing: 0.1
  class_balance: 0.0      # loss weight ~ (1 / class frequency) ** class_balance
  augment: 2              # virtual-wearer copies of each recording
  rotate_deg: 15.0        # inertial sensor mounting (SD per axis)
  gain_sd: 0.2            # log-gain of EMG and insole channels
  offset_deg: 2.0         # goniometer offsets
