# diagnostic_aggregator analyzers for packoff_monitor's /diagnostics (rqt_robot_monitor).
#
#   ros2 run diagnostic_aggregator aggregator_node --ros-args \
#       --params-file $(ros2 pkg prefix packoff_monitor)/share/packoff_monitor/config/packoff_monitor.analyzers.yaml
#   ros2 run rqt_robot_monitor rqt_robot_monitor
#
# Groups the statuses as "Pack-off monitor / Inputs | Observer | Detector". The matches use
# `contains`, so that a monitor started in a namespace (its status names begin with
# `well7/`) lands in the same groups; run one aggregator per monitor and set its `path` to
# the well's name to tell two monitors apart. The alarm itself is on packoff/alarm, not here.
analyzers:
  ros__parameters:
    path: Rig
    packoff_monitor:
      type: diagnostic_aggregator/AnalyzerGroup
      path: Pack-off monitor
      analyzers:
        inputs:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Inputs
          contains: ['packoff_monitor/observer/input/']
          timeout: 5.0
        observer:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Observer
          regex: ['packoff_monitor/observer$']
          timeout: 5.0
        detector:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Detector
          contains: ['packoff_monitor/detector/']
          timeout: 5.0
