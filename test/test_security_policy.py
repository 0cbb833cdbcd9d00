"""The SROS2 access-control policy names exactly what the nodes use (from their code).

The wheels here are built without DDS security, so the policy cannot be
enforced in this environment (docs/deployment.md, "Security"); what is
tested is its content: each node's enclave allows every topic and service
the node's code publishes, subscribes or offers, and nothing of the
package's that it does not; only the operator may call the services and only
the rig gateway may publish the rig inputs.
"""

from fnmatch import fnmatch
from pathlib import Path
import xml.etree.ElementTree as ET

from packoff_testbed.ros_interfaces import node_interfaces, RIG_INPUTS, rig_topics
import pytest

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / 'config' / 'security' / 'packoff_monitor.policy.xml'
NODE_NAMES = {'observer': 'packoff_observer', 'detector': 'packoff_detector'}
#: What every rclpy node needs besides its own interfaces (/clock: use_sim_time's TimeSource).
ROS_TOPICS = {'/rosout', '/parameter_events', '/clock'}


def profile(node_name: str):
    """Return {'publish', 'subscribe', 'reply', 'request'} -> names allowed to ``node_name``."""
    root = ET.parse(POLICY).getroot()
    found = [p for p in root.iter('profile') if p.get('node') == node_name]
    assert len(found) == 1, f'{node_name}: {len(found)} profiles'
    out = {'publish': set(), 'subscribe': set(), 'reply': set(), 'request': set()}
    for group in found[0]:
        for kind in out:
            if group.get(kind) == 'ALLOW':
                out[kind] |= {e.text.strip() for e in group}
    return out


def covered(name: str, allowed) -> bool:
    """Whether ``name`` matches an allowed name (DDS permissions take fnmatch wildcards)."""
    return any(fnmatch(name, a) for a in allowed)


def expected(node: str) -> dict:
    """Return the node's topics and services from its code; rig inputs for 1-9 annulus sensors."""
    used = node_interfaces(node)
    subscribe = set(used['subscribe'])
    if RIG_INPUTS in subscribe:
        subscribe.discard(RIG_INPUTS)
        subscribe |= {t for n in range(1, 10) for t in rig_topics(n)}
    return {'publish': used['publish'], 'subscribe': subscribe, 'reply': used['service']}


def test_policy_is_the_sros2_format():
    root = ET.parse(POLICY).getroot()
    assert root.tag == 'policy' and root.get('version') == '0.2.0'
    enclaves = [e.get('path') for e in root.iter('enclave')]
    assert enclaves == ['/packoff_monitor/observer', '/packoff_monitor/detector',
                        '/packoff_monitor/operator', '/packoff_monitor/rig_gateway']
    for group in root.iter('topics'):
        assert set(group.attrib) <= {'publish', 'subscribe'}
        assert set(group.attrib.values()) == {'ALLOW'}
        assert all(e.tag == 'topic' and e.text.strip() for e in group)
    for group in root.iter('services'):
        assert set(group.attrib) <= {'reply', 'request'}
        assert all(e.tag == 'service' for e in group)


@pytest.mark.parametrize('node', ['observer', 'detector'])
def test_each_node_is_allowed_what_its_code_uses(node):
    allowed = profile(NODE_NAMES[node])
    for kind, names in expected(node).items():
        missing = sorted(n for n in names if not covered(n, allowed[kind]))
        assert not missing, f'{node} may not {kind}: {missing}'
    # Its parameter services (ros2 param set) are answered.
    assert '~/set_parameters' in allowed['reply']
    assert {'/rosout', '/parameter_events'} <= allowed['publish']


@pytest.mark.parametrize('node', ['observer', 'detector'])
def test_each_node_is_allowed_nothing_more(node):
    allowed = profile(NODE_NAMES[node])
    want = expected(node)
    for kind in ('publish', 'subscribe', 'reply'):
        extra = sorted(a for a in allowed[kind]
                       if a not in ROS_TOPICS and not a.startswith('~/')
                       and not any(fnmatch(n, a) for n in want[kind]))
        assert not extra, f'{node} is allowed to {kind} {extra}, which its code does not'
    assert not allowed['request']


def test_only_the_operator_calls_the_services_and_the_gateway_publishes_the_rig():
    services = node_interfaces('detector')['service']
    operator = profile('packoff_operator')
    assert services == operator['request']
    outputs = node_interfaces('observer')['publish'] | node_interfaces('detector')['publish']
    assert outputs <= operator['subscribe']
    gateway = profile('rig_gateway')
    for topic in rig_topics(9):
        assert covered(topic, gateway['publish'])
    # Nobody else may publish a rig input: the nodes only subscribe to them.
    for node in ('packoff_observer', 'packoff_detector', 'packoff_operator'):
        assert not any(covered(t, profile(node)['publish']) for t in rig_topics(9))
