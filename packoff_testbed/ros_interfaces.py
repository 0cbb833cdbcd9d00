"""The package's ROS interfaces as its code declares them (for the tests of config files).

The access-control policy, the diagnostic aggregator's analyzers, the
Foxglove layout and the recording topic list must name the topics and
services the nodes really use. This reads them from the nodes' source (the
``create_publisher`` / ``create_subscription`` / ``create_service`` calls,
parsed with :mod:`ast`) and from :func:`packoff_monitor.rig.channels`, so
that a renamed topic fails those tests instead of silently leaving a
config file behind.
"""

import ast
from pathlib import Path

from packoff_monitor.rig import channels

REPO = Path(__file__).resolve().parents[1]
NODES = {
    'observer': REPO / 'packoff_monitor' / 'ros' / 'observer_node.py',
    'detector': REPO / 'packoff_monitor' / 'ros' / 'detector_node.py',
}
_KINDS = {'create_publisher': 'publish', 'create_subscription': 'subscribe',
          'create_service': 'service', 'create_client': 'client'}
#: Marker for the rig input topics (subscribed per channel in a loop).
RIG_INPUTS = '<rig inputs>'


def _constants(tree) -> dict:
    """Module-level ``NAME = 'string'`` assignments."""
    out = {}
    for node in tree.body:
        if (isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant)
                and isinstance(node.value.value, str)):
            for target in node.targets:
                if isinstance(target, ast.Name):
                    out[target.id] = node.value.value
    return out


def node_interfaces(name: str) -> dict:
    """Return {'publish', 'subscribe', 'service', 'client'} -> set of names of node ``name``.

    A subscription whose topic is a channel's (``ch.topic``) is recorded as
    :data:`RIG_INPUTS`.
    """
    tree = ast.parse(NODES[name].read_text(encoding='utf-8'))
    consts = _constants(tree)
    out = {kind: set() for kind in _KINDS.values()}
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and node.func.attr in _KINDS and len(node.args) >= 2):
            continue
        arg = node.args[1]
        if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
            topic = arg.value
        elif isinstance(arg, ast.Name) and arg.id in consts:
            topic = consts[arg.id]
        elif isinstance(arg, ast.Attribute) and arg.attr == 'topic':
            topic = RIG_INPUTS
        else:
            raise ValueError(f'{NODES[name].name}:{node.lineno}: cannot tell the topic of '
                             f'{node.func.attr} ({ast.unparse(arg)})')
        out[_KINDS[node.func.attr]].add(topic)
    return out


def rig_topics(n_annulus: int) -> list:
    """Return the rig input topics (relative) of a well with ``n_annulus`` annulus sensors."""
    return [c.topic for c in channels(n_annulus)]


def output_topics() -> set:
    """Return the topics the two nodes publish (relative or absolute as in the code)."""
    return set().union(*(node_interfaces(n)['publish'] for n in NODES))


def absolute(topic: str, namespace: str = '/') -> str:
    """Resolve a relative topic name against ``namespace``."""
    if topic.startswith('/'):
        return topic
    return namespace.rstrip('/') + '/' + topic
