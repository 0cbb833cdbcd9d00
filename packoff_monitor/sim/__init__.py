"""Well simulator: the test bed of packoff_monitor (ROS-free).

A distributed, compressible, single-phase (plus free gas) model of a
circulating well -- drillstring, bit nozzles, annulus with tool joints and
bottom hole assembly, MPD choke, back-pressure pump -- with the five
incidents of the paper's Table 1 as physics, seeded sensor noise, and the
ground truth of every run. See ``docs/simulator.md``.

Public API::

    scenario = load_scenario('bags/paper_packoff.scenario.yaml')
    result = simulate(scenario)        # SimResult(series, clean, truth, ...)
    truth = load_truth('bags/paper_packoff')   # from <bag>.truth.json
"""

from packoff_monitor.sim.runner import SimResult, simulate
from packoff_monitor.sim.scenario import (Incident, INCIDENT_TYPES, load_scenario, Scenario,
                                          scenario_from_dict, Schedule)
from packoff_monitor.sim.truth import (load_truth, Truth, truth_path, TruthIncident,
                                       write_truth)

__all__ = ['Incident', 'INCIDENT_TYPES', 'load_scenario', 'load_truth', 'Scenario',
           'scenario_from_dict', 'Schedule', 'SimResult', 'simulate', 'Truth', 'truth_path',
           'TruthIncident', 'write_truth']
