# A csv dataset's config overlay (docs/datasets.md): a shin IMU and one EMG site, three terrains.
# Laid over the packaged default config; the montage replaces the default one whole.
montage:
  name: shin_imu_emg
  signals:
    - {name: shin_acc_x, kind: accelerometer, unit: g, min: -4.0, max: 4.0}
    - {name: shin_acc_y, kind: accelerometer, unit: g, min: -4.0, max: 4.0}
    - {name: shin_acc_z, kind: accelerometer, unit: g, min: -4.0, max: 4.0}
    - {name: shin_gyro_y, kind: gyroscope, unit: deg/s, min: -1000.0, max: 1000.0}
    - {name: emg_ta, kind: emg, unit: mV, min: 0.0, max: 2.0}
terrains: [walking, stairs_up, standing]
safety:
  safe_mode: standing
# Small Kanerva coding so the tests stream this folder in seconds (the default K is 5000).
skc:
  prototypes: 300
  active: [30, 10, 3]
