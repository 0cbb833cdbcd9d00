"""Operator tooling files name the package's own topics and statuses (read from its code).

The diagnostic aggregator's analyzers (config/packoff_monitor.analyzers.yaml)
must place every /diagnostics status the nodes publish, also under a
namespace; the Foxglove layout (config/packoff_monitor.foxglove.json) must
show topics the package has, among them every output that diagnosis.mcap
holds; the recording topic list (config/record_topics.txt) must hold every
input ``review`` reads.
"""

import json
from pathlib import Path
import re

from packoff_monitor import health
from packoff_monitor.health import input_status_name, OBSERVER_STATUS, status_prefix
from packoff_testbed.ros_interfaces import absolute, output_topics, rig_topics
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config'
N_ANNULUS = 4   # the bundled paper well (bags/paper_well.yaml)


def detector_status_names() -> set:
    """Return the detector's /diagnostics status names (the DETECTOR_*_STATUS of health.py)."""
    return {getattr(health, n) for n in dir(health)
            if n.startswith('DETECTOR_') and n.endswith('_STATUS')}


def status_names(namespace: str = '/') -> list:
    """Every /diagnostics status name of the two nodes in ``namespace``."""
    prefix = status_prefix(namespace)
    names = [input_status_name(t) for t in rig_topics(N_ANNULUS)] + [OBSERVER_STATUS]
    names += sorted(detector_status_names())
    return [prefix + n for n in names]


def generic_matches(cfg: dict, name: str) -> bool:
    """diagnostic_aggregator's GenericAnalyzer match rules (startswith, contains, name, regex)."""
    return (any(name.startswith(s) for s in cfg.get('startswith', []))
            or any(s in name for s in cfg.get('contains', []))
            or name in cfg.get('name', []) or name in cfg.get('expected', [])
            or any(re.search(r, name) for r in cfg.get('regex', [])))


@pytest.mark.parametrize('namespace', ['/', '/well7'])
def test_every_status_lands_in_exactly_one_analyzer(namespace):
    doc = yaml.safe_load((CONFIG / 'packoff_monitor.analyzers.yaml').read_text())
    group = doc['analyzers']['ros__parameters']['packoff_monitor']
    assert group['type'] == 'diagnostic_aggregator/AnalyzerGroup'
    analyzers = group['analyzers']
    assert all(a['type'] == 'diagnostic_aggregator/GenericAnalyzer' for a in analyzers.values())
    names = status_names(namespace)
    assert len(detector_status_names()) >= 3
    for name in names:
        hits = [k for k, a in analyzers.items() if generic_matches(a, name)]
        assert len(hits) == 1, (name, hits)


def layout_topics(layout: dict) -> set:
    """Return the topics a Foxglove layout's panels read (message paths and topic fields)."""
    out = set()

    def walk(value):
        if isinstance(value, dict):
            for key, item in value.items():
                if key in ('value', 'topicPath', 'topicToRender') and isinstance(item, str):
                    out.add(re.match(r'(/[\w/]+)', item).group(1))
                walk(item)
        elif isinstance(value, list):
            for item in value:
                walk(item)
    walk(layout['configById'])
    return out


def test_foxglove_layout_shows_the_package_topics():
    layout = json.loads((CONFIG / 'packoff_monitor.foxglove.json').read_text())
    shown = layout_topics(layout)
    outputs = {absolute(t) for t in output_topics()}
    inputs = {absolute(t) for t in rig_topics(N_ANNULUS)}
    assert shown <= outputs | inputs, shown - outputs - inputs
    # Every output the nodes publish (what diagnosis.mcap holds) is on a panel.
    assert outputs <= shown, outputs - shown
    # Panels named in the mosaic exist, and every panel is placed.
    placed = set(re.findall(r'"(\w+![\w-]+)"', json.dumps(layout['layout'])))
    assert placed == set(layout['configById'])


def test_record_topic_list_holds_what_review_reads():
    lines = [x.strip() for x in (CONFIG / 'record_topics.txt').read_text().splitlines()]
    topics = [x for x in lines if x and not x.startswith('#')]
    assert len(topics) == len(set(topics))
    inputs = [absolute(t) for t in rig_topics(N_ANNULUS)]
    assert topics[:len(inputs)] == inputs
    assert set(topics[len(inputs):]) <= {absolute(t) for t in output_topics()}
    text = (CONFIG / 'record_topics.txt').read_text()
    assert 'ros2 bag record -s mcap' in text
