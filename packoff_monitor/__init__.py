"""packoff_monitor: early pack-off diagnosis for drilling rigs (ROS 2 Jazzy).

The algorithm core (:mod:`packoff_monitor.core`), the simulator
(:mod:`packoff_monitor.sim`), the well file and the rig channels are
ROS-free; only :mod:`packoff_monitor.ros` imports rclpy, and only
:mod:`packoff_monitor.bag` imports rosbags (and mcap).
"""

__version__ = '0.1.0'
