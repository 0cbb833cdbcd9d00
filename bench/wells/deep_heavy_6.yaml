# Evaluation well: deeper than the paper's, a denser mud and six wired-pipe
# annulus sensors. SI units; keys as in docs/interface.md ("The well file").
name: deep-heavy-6
vertical_depth_m: 3400.0
drillstring: {inner_diameter_m: 0.1086, outer_diameter_m: 0.127}
hole_diameter_m: 0.2159
annulus_sensor_depths_m: [3400.0, 2900.0, 2300.0, 1700.0, 1100.0, 500.0]
fluid: {density_kg_m3: 1400.0, bulk_modulus_pa: 2.0e9}
choke_downstream_pressure_pa: 1.0e5
