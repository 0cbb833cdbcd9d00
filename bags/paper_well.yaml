# The well of the paper's Sec. 4 (Willersrud et al., IFAC 2015): a 2530 m
# vertical well drilled with water, four wired-pipe annulus sensors.
# SI units throughout. Keys as in docs/interface.md ("The well file").
name: paper-well
vertical_depth_m: 2530.0                      # h_TVD; vertical: measured depth = vertical depth
drillstring: {inner_diameter_m: 0.1086, outer_diameter_m: 0.127}
hole_diameter_m: 0.2159
annulus_sensor_depths_m: [2530.0, 1980.0, 1230.0, 330.0]   # annulus sensor 1 first (deepest)
fluid: {density_kg_m3: 1000.0, bulk_modulus_pa: 2.2e9}
choke_downstream_pressure_pa: 1.0e5
