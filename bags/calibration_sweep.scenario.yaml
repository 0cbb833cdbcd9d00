# Fault-free flow sweep for `calibrate` (paper Sec. 4: 300-1100 L/min): the
# paper well, water, pump flow stepped 300 -> 1100 L/min in steps of
# 100 L/min, each ramped over 10 s and held 120 s (settled after ~20 s),
# choke fixed at 50 %; then, at 1000 L/min, the choke stepped 40 -> 60 -> 50 %
# (120 s each) so that the choke characteristic is seen at more than one
# opening. Noise std = 0.001 x each channel's mean over the whole run.
# Regenerate:
#   python -m packoff_monitor simulate bags/calibration_sweep.scenario.yaml \
#       --out bags/calibration_sweep --force
description: fault-free flow sweep 300-1100 L/min, then choke steps
well: paper_well.yaml
duration_s: 1560.0
sample_rate_hz: 10.0
seed: 20150102
noise: {relative_std: 0.001}
pump_flow_l_min:
  steps: [[0, 300], [120, 400], [240, 500], [360, 600], [480, 700], [600, 800], [720, 900],
          [840, 1000], [960, 1100], [1080, 1000]]
  ramp_s: 10.0
backpressure_pump_flow_l_min: 0.0
choke:
  opening_pct: {steps: [[0, 50], [1200, 40], [1320, 60], [1440, 50]], ramp_s: 5.0}
incidents: []
