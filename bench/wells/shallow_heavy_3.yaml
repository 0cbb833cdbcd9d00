# Evaluation well: shallower than the paper's, a denser mud, a wider hole and
# three wired-pipe annulus sensors. SI units; keys as in docs/interface.md.
name: shallow-heavy-3
vertical_depth_m: 1800.0
drillstring: {inner_diameter_m: 0.1086, outer_diameter_m: 0.127}
hole_diameter_m: 0.2445
annulus_sensor_depths_m: [1800.0, 1200.0, 600.0]
fluid: {density_kg_m3: 1400.0, bulk_modulus_pa: 2.0e9}
choke_downstream_pressure_pa: 1.0e5
