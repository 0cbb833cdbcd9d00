"""The Jazzy typestore of rosbags, shared by every reader and writer of the bag layer."""

from rosbags.typesys import get_typestore, Stores

#: The Jazzy typestore.
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
