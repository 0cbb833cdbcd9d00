"""Issue 13: ``review`` as a reviewer meets it with many bags, as rigs record them.

One review of a folder of bags, run once for the module (``--jobs 2``), is
read by every test: two bags both named ``incident`` (day1/, day2/), a bag
that lacks the pump pressure (fails, the rest go on), and a folder ``rig7/``
holding a bag of a rig without a back-pressure pump or a choke flow meter,
whose annulus sensor 2 is logged at 1 Hz, whose choke opening starts 30 s
late, whose pump flow has a 5 s gap, and whose ``metadata.yaml`` is gone (the
bare ``.mcap`` is read). All
bags are real MCAP bags made from one 12 min simulated run of the paper well
with a 3 bar pack-off in segment 2 at 480 s.
"""

import csv
import json
from pathlib import Path
import shutil

import numpy as np
from packoff_monitor.bag.codec import encode_values
from packoff_monitor.bag.topics import absolute
from packoff_monitor.bag.write import BagWriter, write_rig_bag
from packoff_monitor.rig import channels
from packoff_testbed.tools import run_tool
import pytest

pytestmark = pytest.mark.subprocess
REPO = Path(__file__).resolve().parents[1]
WELL = REPO / 'bags' / 'paper_well.yaml'
BASELINE = '60:420'
_KEYS = [c.key for c in channels(4)]
PA2 = _KEYS.index('annulus_pressure_2_pa')    # annulus sensor 2
UC = _KEYS.index('choke_opening_pct')         # choke opening
QP = _KEYS.index('pump_flow_m3_s')            # pump flow
ABSENT = (4, 5)  # back-pressure pump flow, choke flow


def simulated(duration_s=720.0, packoff=True, seed=13):
    """Return the noisy RigSeries of a short paper-well run (pack-off in segment 2 at 480 s)."""
    from packoff_monitor.sim import scenario_from_dict, simulate
    from packoff_monitor.well import load_well

    raw = {'duration_s': duration_s, 'seed': seed, 'sample_rate_hz': 10.0,
           'noise': {'relative_std': 0.001, 'reference_s': [60.0, 420.0]},
           'pump_flow_l_min': 1000.0, 'backpressure_pump_flow_l_min': 0.0,
           'choke': {'opening_pct': 50.0}, 'incidents': []}
    if packoff:
        raw['incidents'] = [{'name': 'p', 'type': 'pack_off', 'depth_m': 1600.0,
                             'start_s': 480.0, 'ramp_s': 60.0, 'hold_s': 90.0,
                             'release_s': 30.0, 'pressure_drop_pa': 3.0e5}]
    return simulate(scenario_from_dict(raw, well=load_well(WELL))).series


def write_like_a_rig(path, series, *, skip=(), every=None, starts_s=None,
                     rename=None, gaps_s=None) -> Path:
    """Write ``series`` as a bag whose topics leave out ``skip``, some at a lower rate or late.

    ``every``: column -> write one sample in that many; ``starts_s``: column -> first
    time; ``rename``: column -> the rig's own topic name; ``gaps_s``: column -> (from,
    to) with no message.
    """
    every, starts_s, gaps_s = every or {}, starts_s or {}, gaps_s or {}
    chans = [c._replace(topic=(rename or {}).get(j, c.topic))
             for j, c in enumerate(channels(series.n_annulus))]
    stamp = series.start_ns + np.round(np.asarray(series.t_s) * 1e9).astype(np.int64)
    with BagWriter(path) as bag:
        cols = [j for j in range(len(chans)) if j not in skip]
        for j in cols:
            bag.add_connection(absolute(chans[j].topic), chans[j].msgtype)
        keep = {}
        for j in cols:
            k = np.arange(len(stamp))
            sel = (k % every.get(j, 1) == 0) & (series.t_s >= starts_s.get(j, 0.0))
            if j in gaps_s:
                sel &= ~((series.t_s >= gaps_s[j][0]) & (series.t_s < gaps_s[j][1]))
            keep[j] = sel
        enc = {j: encode_values(chans[j].msgtype, stamp, series.matrix[:, j]) for j in cols}
        for k, t_ns in enumerate(stamp.tolist()):
            for j in cols:
                if keep[j][k]:
                    bag.write_raw(absolute(chans[j].topic), t_ns, enc[j][k])
    return Path(path)


@pytest.fixture(scope='module')
def run():
    """Return the simulated run all bags are made of."""
    return simulated()


@pytest.fixture(scope='module')
def fleet(calibration, run, tmp_path_factory):
    """Write the bags and review the folder once; return (root, out, proc)."""
    root = tmp_path_factory.mktemp('fleet')
    s = run
    write_rig_bag(root / 'bags' / 'day1' / 'incident', s)
    shutil.copytree(root / 'bags' / 'day1' / 'incident', root / 'bags' / 'day2' / 'incident')
    write_like_a_rig(root / 'bags' / 'broken', s, skip=(0,))
    rig7 = write_like_a_rig(root / 'bags' / 'rig7' / 'a', s, skip=ABSENT, every={PA2: 10},
                            starts_s={UC: 30.0}, gaps_s={QP: (200.0, 205.0)})
    (rig7 / 'metadata.yaml').unlink()
    out = root / 'out'
    proc = run_tool('review', root / 'bags', '--well', WELL, '--calibration', calibration,
                    '--out', out, '--baseline', BASELINE, '--jobs', '2', '--quiet',
                    '--no-plot', '--no-bag')
    return root, out, proc


def summary(out) -> dict:
    return json.loads((out / 'summary.json').read_text())


def result(out, output) -> dict:
    return next(r for r in summary(out)['results'] if r['output'] == output)


def events(out, output) -> list:
    return [json.loads(x) for x in (out / output / 'events.jsonl').read_text().splitlines()]


# --------------------------------------------------------------------------- 5. many bags

def test_same_names_get_their_own_folders(fleet):
    """Today both write out/incident, the second replacing the first."""
    _, out, _ = fleet
    for day in ('day1', 'day2'):
        raised = [e for e in events(out, f'{day}/incident') if e['event'] == 'raised']
        assert [(e['incident'], e['segment']) for e in raised] == [('pack_off', 2)], raised
    assert not (out / 'incident').exists()


def test_a_bad_bag_is_reported_and_the_rest_go_on(fleet):
    """Today the first bad bag ends the run with no summary; a folder is 'damaged'."""
    _, out, proc = fleet
    assert proc.returncode == 1, proc.stderr
    assert 'Traceback' not in proc.stderr
    errors = [x for x in proc.stderr.splitlines() if ': error: ' in x]
    assert len(errors) == 1 and 'broken' in errors[0], proc.stderr
    doc = summary(out)
    assert (doc['bags'], doc['reviewed'], doc['failed']) == (4, 3, 1), doc
    last = proc.stdout.strip().splitlines()[-1]
    assert last.startswith('1 failed: broken (') and 'rig/pump_pressure' in last, last
    assert 'bag(s) found' in proc.stdout


def test_missing_topic_lists_the_bags_topics_with_types(fleet):
    _, out, _ = fleet
    err = result(out, 'broken')['error']
    assert 'topic /rig/pump_pressure is not in the bag' in err, err
    assert '/rig/choke_opening [std_msgs/msg/Float64]' in err, err
    assert '/rig/downhole/annulus_pressure_1 [sensor_msgs/msg/FluidPressure]' in err, err


# ------------------------------------------------------------------------------ 6. outputs

def test_events_carry_utc_and_the_peak(fleet):
    """Today: seconds only; magnitude_pa at confirmation (a fraction of the peak)."""
    _, out, _ = fleet
    evs = events(out, 'day1/incident')
    head, raised = evs[0], [e for e in evs if e['event'] == 'raised'][0]
    assert head['event'] == 'review' and head['utc'].endswith('Z')
    assert raised['utc'].startswith('20') and raised['utc'].endswith('Z')
    assert raised['magnitude_pa'] < 1.0e5 < raised['peak_magnitude_pa']
    assert abs(raised['peak_magnitude_pa'] - 3.0e5) < 0.15 * 3.0e5, raised
    assert 540.0 <= raised['peak_t_s'] <= 660.0, raised
    assert raised['peak_utc'] > raised['utc']


def test_summary_json_and_csv(fleet):
    _, out, _ = fleet
    rows = list(csv.DictReader((out / 'summary.csv').open()))
    by = {r['output']: r for r in rows}
    assert by['day1/incident']['status'] == 'alarm'
    assert by['day1/incident']['incident'] == 'pack_off'
    assert by['day1/incident']['raised_utc'].endswith('Z')
    assert by['broken']['status'] == 'failed' and 'pump_pressure' in by['broken']['note']
    inputs = {c['topic']: c for c in result(out, 'day1/incident')['inputs']}
    pp = inputs['/rig/pump_pressure']
    assert pp['messages'] == 7200 and abs(pp['rate_hz'] - 10.0) < 1e-6 and pp['gaps'] == 0
    assert set(pp['screened_samples']) >= {'missing', 'implausible', 'spike', 'frozen'}


def test_bag_without_metadata_late_topic_and_slow_pressure(fleet):
    """Today: 'damaged', the late topic 'implausible NaN', 1 Hz readings held out as spikes."""
    _, out, proc = fleet
    r = result(out, 'a')
    assert r['status'] == 'reviewed', r
    assert any('no metadata.yaml; read the storage file' in w for w in r['warnings'])
    assert any('topic /rig/choke_opening starts at 30.0 s' in w for w in r['warnings'])
    assert not any('implausible' in w and 'choke_opening' in w for w in r['warnings'])
    inputs = {c['topic']: c for c in r['inputs']}
    pa2 = inputs['/rig/downhole/annulus_pressure_2']
    assert abs(pa2['rate_hz'] - 1.0) < 1e-6
    assert pa2['screened_samples']['spike'] == 0, pa2
    qp = inputs['/rig/pump_flow']
    assert qp['gaps'] == 1 and abs(qp['longest_gap_s'] - 5.1) < 1e-6, qp
    raised = [e for e in events(out, 'a') if e['event'] == 'raised']
    assert [(e['incident'], e['segment']) for e in raised] == [('pack_off', 2)], raised


# -------------------------------------------------------------- 3. channels a rig may not have

def test_rig_without_backpressure_pump_or_choke_meter(fleet):
    """Today: 'topic /rig/backpressure_pump_flow is not in the bag', exit 1."""
    _, out, _ = fleet
    r = result(out, 'a')
    assert r['channels_absent'] == ['/rig/backpressure_pump_flow', '/rig/choke_flow']
    assert len(r['cannot_tell']) == 2 and 'Δq̂' in r['cannot_tell'][1]
    head = events(out, 'a')[0]
    assert head['channels_absent'] == r['channels_absent']
    assert head['cannot_tell'] == r['cannot_tell']


# --------------------------------------------------------------------------- 7. remapping

def test_remap_file_and_unknown_from(calibration, run, tmp_path):
    """Today: no --remap-file; a typo in FROM is accepted and the default topic used."""
    renamed = write_like_a_rig(tmp_path / 'renamed', run, rename={3: '/well7/mud_pump_flow'})
    remap = tmp_path / 'remap.yaml'
    remap.write_text('rig/pump_flow: /well7/mud_pump_flow\n')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('rig/pump_flwo: /well7/mud_pump_flow\n')
    proc = run_tool('review', renamed, '--well', WELL, '--calibration', calibration,
                    '--out', tmp_path / 'o', '--baseline', BASELINE, '--remap-file', bad,
                    '--quiet', '--no-plot', '--no-bag')
    assert proc.returncode == 1
    line = proc.stderr.strip().splitlines()[-1]
    assert "bad.yaml: key 'rig/pump_flwo'" in line and 'not an input topic' in line, line
    assert 'rig/pump_flow' in line and 'Traceback' not in proc.stderr
    proc = run_tool('review', renamed, '--well', WELL, '--calibration', calibration,
                    '--out', tmp_path / 'o', '--baseline', BASELINE, '--remap-file', remap,
                    '--quiet', '--no-plot', '--no-bag')
    assert proc.returncode == 0, proc.stderr
    inputs = {c['channel']: c for c in result(tmp_path / 'o', 'renamed')['inputs']}
    assert inputs['pump_flow_m3_s']['topic'] == '/well7/mud_pump_flow'


# ------------------------------------------------------------------------ 5. a fleet on Dask

def test_dask_local_cluster_runs_the_same_jobs(calibration, fleet, tmp_path):
    """The per-bag job on a 2-worker local dask.distributed cluster gives the same events."""
    distributed = pytest.importorskip('distributed')
    from packoff_monitor.cli.review import run_jobs
    from packoff_monitor.review.job import ReviewOptions

    root, out, _ = fleet
    bags = [root / 'bags' / 'day1' / 'incident', root / 'bags' / 'broken']
    opts = ReviewOptions(well_path=str(WELL), calibration_path=str(calibration),
                         baseline=BASELINE, plot=False, write_bag=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        results = run_jobs(bags, ['day1/incident', 'broken'], tmp_path, opts,
                           dask=cluster.scheduler_address)
    assert [r.ok for r in results] == [True, False]
    ours = [e for e in results[0].events if e['event'] != 'review']
    local = [e for e in events(out, 'day1/incident') if e['event'] != 'review']
    assert ours == local
    assert 'pump_pressure' in results[1].error


def _event(kind, t, incident, segment=None):
    """Return a detector event (an idle output with the event's fields), onset 10 s before."""
    from dataclasses import replace

    from packoff_monitor.core.outputs import idle_output
    return replace(idle_output('x', 0.0), t_s=t, onset_s=t - 10.0, event=kind,
                   incident=incident, segment=segment)


def test_an_alarm_raised_on_top_of_another_is_cleared_with_it():
    """events.jsonl: raised A, B raised on top, cleared: both alarms cleared, each its peak."""
    from types import SimpleNamespace

    from packoff_monitor.review.summary import alarm_records

    event = _event
    t = np.arange(0.0, 1000.0, 1.0)
    mag = np.where((t > 90) & (t < 600), 1.0e5 + 10.0 * t, np.nan)
    run = SimpleNamespace(t_s=t, magnitude_pa=mag)
    recs = alarm_records([event('raised', 100.0, 'pack_off', 1),
                          event('raised', 300.0, 'pack_off', 3),
                          event('cleared', 600.0, 'pack_off', 3)], run, 0)
    raised = [r for r in recs if r['event'] == 'raised']
    assert [r['alarm_id'] for r in raised] == [1, 2]
    assert all(r['cleared'] for r in raised)
    # each alarm's peak up to the clear that ended both
    assert [r['peak_t_s'] for r in raised] == [599.0, 599.0]


def test_an_operating_point_bias_is_no_alarm_in_events_jsonl():
    """A ``rereferenced`` event between two alarms: written, with no alarm id, counted as none."""
    from types import SimpleNamespace

    from packoff_monitor.review.summary import alarm_records

    event = _event
    t = np.arange(0.0, 1000.0, 1.0)
    run = SimpleNamespace(t_s=t, magnitude_pa=np.full(len(t), np.nan))
    recs = alarm_records([event('raised', 100.0, 'gas_influx'),
                          event('cleared', 200.0, 'gas_influx'),
                          event('rereferenced', 600.0, 'none'),
                          event('raised', 900.0, 'pack_off', 2)], run, 0)
    assert [r['event'] for r in recs] == ['raised', 'cleared', 'rereferenced', 'raised']
    bias = recs[2]
    assert bias['alarm_id'] is None and bias['incident'] == 'none'
    assert bias['cleared'] is None and bias['peak_magnitude_pa'] is None
    assert [r['alarm_id'] for r in recs if r['event'] == 'raised'] == [1, 2]
