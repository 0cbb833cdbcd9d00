# The paper's Sec. 4 run (Willersrud et al., IFAC 2015), on our simulator:
# the 2530 m vertical paper well drilled with water at 1000 L/min, MPD choke
# fixed, no back-pressure pump, fault-free from 5 to 40 min, then three
# pack-offs between annulus sensors 1-2, 2-3 and 3-4 (segments 1, 2, 3) with
# different magnitudes; after the second the operator raises the flow to
# 1100 L/min. Noise std = 0.001 x the fault-free mean of each channel.
# Regenerate:
#   python -m packoff_monitor simulate bags/paper_packoff.scenario.yaml \
#       --out bags/paper_packoff --force
description: paper Sec. 4, three pack-offs
well: paper_well.yaml
duration_s: 5700.0            # 95 min
sample_rate_hz: 10.0
seed: 20150101
noise: {relative_std: 0.001, reference_s: [300.0, 2400.0]}
pump_flow_l_min: {steps: [[0.0, 1000.0], [4200.0, 1100.0]], ramp_s: 30.0}
backpressure_pump_flow_l_min: 0.0
choke: {opening_pct: 50.0}
incidents:
  - {name: pack_off_1, type: pack_off, depth_m: 2250.0, start_s: 2700.0, ramp_s: 90.0,
     hold_s: 240.0, release_s: 60.0, pressure_drop_pa: 3.0e+5}
  - {name: pack_off_2, type: pack_off, depth_m: 1600.0, start_s: 3600.0, ramp_s: 120.0,
     hold_s: 240.0, release_s: 60.0, pressure_drop_pa: 2.0e+5}
  - {name: pack_off_3, type: pack_off, depth_m: 800.0, start_s: 4800.0, ramp_s: 90.0,
     hold_s: 240.0, release_s: 60.0, pressure_drop_pa: 4.0e+5}
