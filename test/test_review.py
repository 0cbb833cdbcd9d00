"""``calibrate`` and ``review`` as a reviewer runs them, on the bundled bags.

The acceptance figures of the bundled ``paper_packoff`` bag (three pack-offs,
segments 1, 2, 3, each confirmed within 60 s, no other confirmed alarm,
magnitude within 15 % of the truth at the peak) are checked on the files the
command line writes, since that is what a reviewer reads.
"""

import json
from pathlib import Path

import numpy as np
from packoff_monitor.bag.codec import decode_values
from packoff_monitor.bag.read import bag_start_ns, bag_topics, iter_raw
from packoff_monitor.bag.series import read_rig_series
from packoff_monitor.bag.write import write_rig_bag
from packoff_monitor.rig import FLOAT64
from packoff_monitor.sim import load_truth
from packoff_testbed.tools import run_tool
import pytest
import yaml

pytestmark = pytest.mark.subprocess     # runs the calibrate and review commands
REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / 'bags'
WELL = BAGS / 'paper_well.yaml'
SPEC_EVENT_KEYS = {'event', 't_s', 'onset_s', 'incident', 'segment', 'segment_top_m',
                   'segment_bottom_m', 'magnitude_pa'}


@pytest.fixture(scope='module')
def calibration(tmp_path_factory):
    out = tmp_path_factory.mktemp('cal') / 'cal.yaml'
    proc = run_tool('calibrate', BAGS / 'calibration_sweep', '--well', WELL, '--out', out)
    assert proc.returncode == 0, proc.stderr
    assert 'R2' in proc.stdout and 'annulus segment 4' in proc.stdout
    # The storage factors the sweep gave, said and written (docs/interface.md).
    line = next(x for x in proc.stdout.splitlines() if x.startswith('storage: '))
    written = yaml.safe_load(out.read_text())['storage_factors']
    assert f"annulus {written['annulus']:.3f} x V/beta" in line, line
    assert out.with_suffix('.png').stat().st_size > 20_000
    return out


@pytest.fixture(scope='module')
def reviewed(calibration, tmp_path_factory):
    out = tmp_path_factory.mktemp('review')
    proc = run_tool('review', BAGS / 'paper_packoff', '--well', WELL, '--calibration',
                    calibration, '--out', out, '--quiet')
    assert proc.returncode == 0, proc.stderr
    return out / 'paper_packoff', proc


def test_events_follow_the_spec(reviewed):
    out, proc = reviewed
    lines = (out / 'events.jsonl').read_text().splitlines()
    assert lines, 'no events'
    events = [json.loads(line) for line in lines]
    times = [e['t_s'] for e in events]
    assert times == sorted(times)
    assert events[0]['event'] == 'review' and events[0]['baseline']['check'] == 'ok'
    for e in events[1:]:
        assert set(e) >= SPEC_EVENT_KEYS | {'utc', 'peak_magnitude_pa', 'peak_t_s'}
        assert e['event'] in ('raised', 'peak', 'cleared')
        assert e['onset_s'] <= e['t_s']
    # Each pack-off is raised while its magnitude still grows; its peak event then gives
    # within 5 % the alarm's peak that the review finds over the whole alarm.
    raised = [e for e in events if e['event'] == 'raised']
    peaks = [e for e in events if e['event'] == 'peak']
    assert [e['alarm_id'] for e in peaks] == [e['alarm_id'] for e in raised]
    for r, p in zip(raised, peaks):
        assert r['magnitude_pa'] < 0.5 * p['magnitude_pa'], r
        assert r['t_s'] < p['t_s'] and p['segment'] == r['segment']
        assert p['magnitude_pa'] == pytest.approx(p['peak_magnitude_pa'], rel=0.05)
    assert 'paper_packoff' in proc.stdout and 'alarms' in proc.stdout  # summary table
    assert (out.parent / 'summary.json').is_file() and (out.parent / 'summary.csv').is_file()


def test_paper_packoff_acceptance(reviewed):
    out, _ = reviewed
    events = [json.loads(line) for line in (out / 'events.jsonl').read_text().splitlines()]
    raised = [e for e in events if e['event'] == 'raised']
    truth = load_truth(BAGS / 'paper_packoff')
    packoffs = [i for i in truth.incidents if i.type == 'pack_off']
    assert [e['incident'] for e in raised] == ['pack_off'] * 3, raised
    assert [e['segment'] for e in raised] == [1, 2, 3]
    for e, inc in zip(raised, packoffs):
        assert inc.start_s <= e['t_s'] <= inc.start_s + 60.0, (e, inc)
        seg = inc.segment
        assert (e['segment_bottom_m'], e['segment_top_m']) == \
            ([2530.0, 1980.0, 1230.0, 330.0][seg - 1], [1980.0, 1230.0, 330.0, 0.0][seg - 1])


def test_magnitude_at_peak_within_15_percent(reviewed):
    out, _ = reviewed
    truth = load_truth(BAGS / 'paper_packoff')
    mags = {}
    for topic, _, t_ns, raw in iter_raw(out / 'diagnosis.mcap', {'/packoff/magnitude'}):
        mags[t_ns] = decode_values(FLOAT64, [raw])[0]
    start_ns = bag_start_ns(BAGS / 'paper_packoff')
    t_mag = (np.array(sorted(mags)) - start_ns) * 1e-9
    v_mag = np.array([mags[k] for k in sorted(mags)])
    for inc in (i for i in truth.incidents if i.type == 'pack_off'):
        in_inc = (truth.t_s >= inc.start_s) & (truth.t_s < inc.end_s)
        k_peak = np.flatnonzero(in_inc)[np.argmax(truth.packoff_pressure_drop_pa[in_inc])]
        # the end of the hold, where the estimate has settled on the peak value
        plateau = in_inc & (truth.packoff_pressure_drop_pa >= 0.98 * inc.peak_pressure_drop_pa)
        t_end = truth.t_s[np.flatnonzero(plateau)[-1]]
        near = np.abs(t_mag - t_end) <= 0.5
        assert near.any(), f'no magnitude published near {t_end} s'
        est = float(np.median(v_mag[near]))
        true = float(truth.packoff_pressure_drop_pa[k_peak])
        assert abs(est - true) <= 0.15 * true, (inc.name, est, true)


def test_report_and_diagnosis_bag(reviewed):
    out, _ = reviewed
    png = out / 'report.png'
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 100_000
    assert (out / 'diagnosis.mcap').is_file()     # one MCAP file, not a bag directory
    from mcap.reader import make_reader
    with open(out / 'diagnosis.mcap', 'rb') as fh:
        summary = make_reader(fh).get_summary()
    assert summary.statistics.message_count > 0
    assert {s.name for s in summary.schemas.values()} >= {'std_msgs/msg/Float64'}
    topics = bag_topics(out / 'diagnosis.mcap')
    assert topics == {'/packoff/estimates': 'std_msgs/msg/Float64MultiArray',
                      '/packoff/alarm': 'diagnostic_msgs/msg/DiagnosticArray',
                      '/packoff/location': 'diagnostic_msgs/msg/DiagnosticArray',
                      '/packoff/magnitude': 'std_msgs/msg/Float64',
                      '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray
    levels, first_est = set(), None
    for topic, _, _, raw in iter_raw(out / 'diagnosis.mcap',
                                           {'/packoff/alarm', '/packoff/estimates'}):
        if topic == '/packoff/alarm':
            status = deserialize_message(raw, DiagnosticArray).status[0]
            assert status.name == 'packoff_monitor/incident'
            keys = {kv.key for kv in status.values}
            assert {'incident', 'segment', 'segment_top_m', 'segment_bottom_m',
                    'magnitude_pa', 'g', 'h', 'onset_time'} <= keys
            levels.add(status.level)
            if status.level == b'\x02' and 'PACK-OFF' in status.message:
                assert 'annulus segment' in status.message and 'bar' in status.message
        elif first_est is None:
            first_est = deserialize_message(raw, Float64MultiArray)
    assert levels == {b'\x00', b'\x01', b'\x02'}
    labels = first_est.layout.dim[0].label.split(',')
    assert labels[:7] == ['theta_d', 'theta_b', 'theta_a', 'theta_a1', 'theta_a2',
                          'theta_a3', 'theta_a4']
    assert 'delta_q_m3_s' in labels and len(first_est.data) == len(labels)


def test_bad_input_is_one_line_and_nonzero(calibration, tmp_path):
    cases = [
        (['review', tmp_path / 'absent', '--well', WELL, '--calibration', calibration],
         'bag not found'),
        (['review', BAGS / 'paper_packoff', '--well', tmp_path / 'w.yaml',
          '--calibration', calibration], 'file not found'),
        (['review', BAGS / 'paper_packoff', '--well', WELL, '--calibration', calibration,
          '--baseline', '40:5'], '--baseline'),
        (['calibrate', BAGS / 'calibration_sweep', '--well', WELL,
          '--remap', 'rig/pump_flow:=/nowhere'], '/nowhere is not in the bag'),
    ]
    for args, expected in cases:
        args = args + ['--out', tmp_path / 'o']
        proc = run_tool(*args)
        assert proc.returncode == 1, (args, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0], (args, proc.stderr)


def test_well_with_more_sensors_than_bag_names_topic(calibration, tmp_path):
    well = tmp_path / 'well5.yaml'
    well.write_text(WELL.read_text().replace('[2530.0, 1980.0, 1230.0, 330.0]',
                                             '[2530.0, 1980.0, 1230.0, 330.0, 100.0]'))
    proc = run_tool('review', BAGS / 'paper_packoff', '--well', well, '--calibration',
                    calibration, '--out', tmp_path / 'o')
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert '/rig/downhole/annulus_pressure_5' in lines[0] or 'a5' in lines[0], lines


def test_frozen_sensor_bag_is_reviewed_with_merged_segments(calibration, tmp_path):
    """A bag whose annulus sensor 3 freezes at 1500 s: said on stderr and in the summary.

    The later pack-offs (true segments 2 and 3) are raised in the merged segments 2-3.
    """
    from packoff_monitor.rig import RigSeries

    s = read_rig_series(BAGS / 'paper_packoff', 4)
    m = s.matrix.copy()
    k = int(np.searchsorted(s.t_s, 1500.0))
    m[k:, 10] = m[k, 10]
    bag = write_rig_bag(tmp_path / 'frozen', RigSeries(s.t_s, m, s.start_ns))
    proc = run_tool('review', bag, '--well', WELL, '--calibration', calibration,
                    '--out', tmp_path / 'o', '--quiet', '--no-plot')
    assert proc.returncode == 0, proc.stderr
    warned = [x for x in proc.stderr.splitlines() if 'annulus_pressure_3' in x]
    assert any('frozen sample(s) held out (first at 1509.9 s)' in x for x in warned), warned
    assert any('out of use (frozen): annulus segments 2 and 3 are monitored as one' in x
               for x in warned), warned
    assert 'sensor: at 1514.8 s: annulus sensor 3' in proc.stdout
    events = [json.loads(x) for x in (tmp_path / 'o' / 'frozen' / 'events.jsonl')
              .read_text().splitlines()]
    raised = [(e['segment'], e['segment_bottom_m'], e['segment_top_m'])
              for e in events if e['event'] == 'raised']
    assert raised == [(1, 2530.0, 1980.0), (2, 1980.0, 330.0), (2, 1980.0, 330.0)]
