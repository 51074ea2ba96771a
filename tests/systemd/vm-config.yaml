# The systemd VM's config (tests/systemd): socketcan on vcan0, a light learner (the VM's CPU is
# emulated), checkpoints every few seconds; everything else the defaults (the paper montage).
skc: {prototypes: 400, active: [40, 12, 4]}
policy: {encoder: [16, 8], head: [8]}
learner: {buffer_capacity: 200, batch_recent: 4, batch_replay: 4, calibration_samples: 64, requantize_every: 25}
safety: {min_learner_updates: 20, max_deadline_misses: 100000}
checkpoint: {interval_s: 5.0}
# Emulated, the 33 Hz loop misses its deadlines, and DEADLINE_MISSES withholds the watchdog by design
# (systemd then kills it, as it should on the exo): 10 Hz and a high miss limit here, the VM only.
loop: {rate_hz: 10.0}
can: {interface: socketcan, channel: vcan0, bitrate: 1000000}
zenoh: {mode: peer, listen: [tcp/127.0.0.1:7447], connect: [], multicast_scouting: false}
