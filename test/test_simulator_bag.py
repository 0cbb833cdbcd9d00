"""The ``simulate`` command: bag round trip (rosbags and rclpy), truth sidecar, errors."""

from pathlib import Path

import numpy as np
from packoff_monitor.bag.read import bag_topics, iter_raw
from packoff_monitor.bag.series import read_rig_series
from packoff_monitor.bag.typestore import TYPESTORE
from packoff_monitor.cli.simulate import main, TRUTH_TOPICS
from packoff_monitor.rig import channels
from packoff_monitor.sim import load_scenario, load_truth, simulate
import pytest

REPO = Path(__file__).resolve().parents[1]

SCENARIO = """\
well: {well}
duration_s: 120.0
sample_rate_hz: 10.0
seed: 7
noise: {{relative_std: 0.001}}
pump_flow_l_min: 1000
choke: {{opening_pct: 50}}
incidents:
  - {{type: pack_off, depth_m: 1600.0, start_s: 40.0, ramp_s: 20.0, hold_s: 30.0,
     release_s: 10.0, pressure_drop_pa: 2.0e+5}}
"""


@pytest.fixture(scope='module')
def simulated(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('sim')
    scenario = tmp / 'short.scenario.yaml'
    scenario.write_text(SCENARIO.format(well=REPO / 'bags' / 'paper_well.yaml'))
    out = tmp / 'short'
    assert main([str(scenario), '--out', str(out)]) == 0
    return scenario, out


def test_bag_holds_the_simulated_series(simulated):
    scenario, out = simulated
    assert (out / 'metadata.yaml').exists()
    expected = simulate(load_scenario(scenario))
    series = read_rig_series(out, 4, sample_rate_hz=10.0)
    assert len(series) == len(expected.series)
    np.testing.assert_array_equal(series.matrix, expected.series.matrix)
    assert series.start_ns == expected.series.start_ns
    topics = bag_topics(out)
    for c in channels(4):
        if c.key == 'mpd_setpoint_pa':     # a fixed choke: no MPD set point written
            assert '/' + c.topic not in topics
            continue
        assert topics['/' + c.topic] == c.msgtype
    for topic, msgtype in TRUTH_TOPICS.items():
        assert topics[topic] == msgtype


def test_truth_topics_decode_with_rosbags_and_rclpy(simulated):
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64, String
    _, out = simulated
    truth = load_truth(out)
    drops, segments, names = [], [], []
    for topic, msgtype, t_ns, raw in iter_raw(out, list(TRUTH_TOPICS)):
        assert msgtype == TRUTH_TOPICS[topic]
        ours = TYPESTORE.deserialize_cdr(raw, msgtype)
        theirs = deserialize_message(raw, String if msgtype.endswith('String') else Float64)
        assert ours.data == theirs.data
        {'/sim/truth/packoff_pressure_drop_pa': drops, '/sim/truth/segment': segments,
         '/sim/truth/incident': names}[topic].append((t_ns, ours.data))
    assert len(drops) == len(segments) == len(names) == 120     # 1 Hz
    t0 = drops[0][0]
    active = [(t - t0) / 1e9 for t, s in segments if s == 2.0]
    assert active[0] == pytest.approx(40.0) and active[-1] == pytest.approx(99.0)
    assert {n for _, n in names} == {'none', 'pack_off'}
    assert max(d for _, d in drops) == pytest.approx(2.0e5, rel=0.02)
    # the sidecar's 1 Hz series is the same as the topic
    np.testing.assert_allclose(truth.packoff_pressure_drop_pa, [d for _, d in drops], atol=0.1)


def test_sidecar(simulated):
    _, out = simulated
    assert (out.parent / 'short.truth.json').exists()
    truth = load_truth(str(out) + '/')
    (inc,) = truth.incidents
    assert (inc.type, inc.segment, inc.start_s, inc.end_s, inc.depth_m) == \
        ('pack_off', 2, 40.0, 100.0, 1600.0)
    assert inc.peak_pressure_drop_pa == pytest.approx(2.0e5, rel=0.02)
    assert truth.packoff_segment(50.0) == 2 and truth.packoff_segment(30.0) is None
    assert load_truth(out.parent / 'short.truth.json').incidents == truth.incidents


def test_cli_errors_are_one_line(tmp_path, capsys, simulated):
    scenario, out = simulated
    assert main([str(tmp_path / 'missing.yaml'), '--out', str(tmp_path / 'b')]) == 1
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'missing.yaml' in err
    assert main([str(scenario), '--out', str(out)]) == 1        # exists, no --force
    assert 'already exists' in capsys.readouterr().err
    bad = tmp_path / 'bad.yaml'
    bad.write_text(SCENARIO.format(well=REPO / 'bags' / 'paper_well.yaml')
                   .replace('duration_s: 120.0', 'duration_s: -1'))
    assert main([str(bad), '--out', str(tmp_path / 'b')]) == 1
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'duration_s' in err
    assert not (tmp_path / 'b').exists()


def test_load_truth_missing(tmp_path):
    from packoff_monitor.errors import ScenarioError
    with pytest.raises(ScenarioError, match='truth sidecar not found'):
        load_truth(tmp_path / 'nothing')
