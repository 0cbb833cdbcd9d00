"""Topic names in bags (ROS-free)."""


def absolute(topic: str) -> str:
    """Resolve a relative topic name against the root namespace (bags store them absolute)."""
    return topic if topic.startswith('/') else '/' + topic
