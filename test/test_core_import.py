"""The core imports without ROS: no rclpy, no rosbags."""

import subprocess
import sys

import pytest

pytestmark = pytest.mark.subprocess

CODE = ('import sys\n'
        'import packoff_monitor.core\n'
        'import packoff_monitor.core.hydraulics, packoff_monitor.core.observer\n'
        'import packoff_monitor.core.glrt, packoff_monitor.core.detector\n'
        'import packoff_monitor.core.pipeline, packoff_monitor.core.synthetic\n'
        'import packoff_monitor.core.sampling\n'
        "bad = [m for m in ('rclpy', 'rosbags') if m in sys.modules]\n"
        "print(','.join(bad))\n")


def test_core_is_ros_free():
    """A fresh interpreter imports every core module and neither rclpy nor rosbags."""
    out = subprocess.run([sys.executable, '-c', CODE], capture_output=True, text=True,
                         timeout=60, check=True)
    assert out.stdout.strip() == ''


def test_bag_codec_is_ros_free():
    """The observer node's CDR decoding (bag.codec) loads neither rclpy nor rosbags nor mcap."""
    code = ('import sys\n'
            'import packoff_monitor.bag.codec\n'
            "print(','.join(m for m in ('rclpy', 'rosbags', 'mcap') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60, check=True)
    assert out.stdout.strip() == ''
