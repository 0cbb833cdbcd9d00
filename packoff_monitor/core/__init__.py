"""ROS-free diagnosis core: hydraulics, adaptive observer, GLRT detector.

The core imports numpy and scipy only (never rclpy or rosbags), so that the
rclpy nodes, the offline review and the tests all run the same code.

Modules
-------
hydraulics
    Friction model (eq. 2), calibration by regression on a flow sweep,
    hydrostatics and the choke characteristic.
observer
    Adaptive observer (eq. 3-4) estimating the friction parameters and
    the flow difference.
glrt
    Moving-window GLRT (eq. 7-8), Weibull thresholds (eq. 14) and the
    direction tests (eq. 11).
detector
    Detection, isolation, localization, confirmation and magnitude (eq. 15):
    :class:`Detector`, composing
detector_config
    DetectorConfig, the incidents, the estimate columns by label.
baseline
    The fault-free baseline (μ0, S, Weibull thresholds): learned, saved, loaded.
holds
    The known-change hold rule (pump and choke moves).
reference
    μ0 moved with the pump flow by the calibrated drift.
isolation
    Isolation (eq. 9, 11) and localization (eq. 12-13) with the plausibility rule.
segments
    Segment topology with sensors out of use; Θ_I statistics on merged segments.
confirmation
    The alarm state machine: confirm, revise, clear, restore.
session
    A long-running detector: event log, restore, baseline learning, new runs,
    acknowledgement (what the detector node calls).
pipeline
    :func:`diagnose`, what the offline review calls.
sampling
    The sampling rule (zero-order hold on the pipeline's grid) that the
    review's bag reading and the observer node's sampler both call.
"""
