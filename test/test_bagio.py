"""Bag layer: bulk CDR codec against rosbags' and rclpy's serialisers, round trips, errors."""

from pathlib import Path
import shutil

import numpy as np
from packoff_monitor.alarm import Status
from packoff_monitor.bag import codec
from packoff_monitor.bag.codec import (decode_values, DIAGNOSTIC_ARRAY, encode_values,
                                       FLOAT64_MULTI_ARRAY, multiarray_prefix)
from packoff_monitor.bag.read import _fast_read, bag_topics, iter_raw, read_channels
from packoff_monitor.bag.series import read_rig_series
from packoff_monitor.bag.topics import absolute
from packoff_monitor.bag.typestore import TYPESTORE
from packoff_monitor.bag.write import BagWriter, write_diagnosis_bag, write_rig_bag
from packoff_monitor.core.sampling import zero_order_hold
from packoff_monitor.errors import BagError
from packoff_monitor.rig import channels, FLOAT64, FLUID_PRESSURE, RigSeries
import pytest

SEED = 20261213


def _series(n=50, n_annulus=4, seed=SEED):
    rng = np.random.default_rng(seed)
    t_s = np.arange(n) * 0.1
    matrix = rng.uniform(1e5, 4e7, size=(n, 8 + n_annulus))
    return RigSeries(t_s=t_s, matrix=matrix, start_ns=1_700_000_000_123_000_000)


@pytest.mark.parametrize('frame_id', ['', 'rig', 'standpipe_sensor_01'])
def test_bulk_encoding_matches_typestore(frame_id):
    rng = np.random.default_rng(SEED)
    stamps = rng.integers(0, 2**31 * 10**9, size=20)  # int32 seconds
    values = rng.normal(size=20) * 1e7
    raws = encode_values(FLUID_PRESSURE, stamps, values, frame_id=frame_id)
    for raw, stamp, value in zip(raws, stamps, values):
        msg = TYPESTORE.deserialize_cdr(raw, FLUID_PRESSURE)
        assert msg.fluid_pressure == value
        assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == stamp
        assert msg.header.frame_id == frame_id
        # identical bytes to the typestore's own serialiser
        assert TYPESTORE.serialize_cdr(msg, FLUID_PRESSURE) == raw
    np.testing.assert_array_equal(decode_values(FLUID_PRESSURE, raws), values)


def test_bulk_decoding_of_typestore_messages_float64():
    Float64 = TYPESTORE.types[FLOAT64]
    values = [0.0, -1.5, 1e-300, 3.25e7]
    raws = [TYPESTORE.serialize_cdr(Float64(data=v), FLOAT64) for v in values]
    assert raws == encode_values(FLOAT64, np.zeros(4, int), np.array(values))
    np.testing.assert_array_equal(decode_values(FLOAT64, raws), values)


def test_mixed_frame_ids_decode():
    Msg = TYPESTORE.types[FLUID_PRESSURE]
    Header = TYPESTORE.types['std_msgs/msg/Header']
    Time = TYPESTORE.types['builtin_interfaces/msg/Time']
    raws, values = [], []
    for k, fid in enumerate(['', 'a', 'ab', 'abc', 'abcd', 'abcde', 'abcdefghi']):
        v = 1e5 * (k + 1)
        msg = Msg(header=Header(stamp=Time(sec=k, nanosec=7), frame_id=fid),
                  fluid_pressure=v, variance=2.0)
        raws.append(TYPESTORE.serialize_cdr(msg, FLUID_PRESSURE))
        values.append(v)
    np.testing.assert_array_equal(decode_values(FLUID_PRESSURE, raws), values)


def test_big_endian_messages_decode_like_little_endian_ones():
    """The bulk gather and the one-message decoders read the same offsets, either endianness."""
    Msg = TYPESTORE.types[FLUID_PRESSURE]
    Header = TYPESTORE.types['std_msgs/msg/Header']
    Time = TYPESTORE.types['builtin_interfaces/msg/Time']
    Float64 = TYPESTORE.types[FLOAT64]
    raws, values = [], []
    for k, fid in enumerate(['', 'a', 'abcd', 'abcdefghi']):
        msg = Msg(header=Header(stamp=Time(sec=k, nanosec=7), frame_id=fid),
                  fluid_pressure=1e5 * (k + 1), variance=2.0)
        raws.append(bytes(TYPESTORE.serialize_cdr(msg, FLUID_PRESSURE,
                                                  little_endian=bool(k % 2))))
        values.append(1e5 * (k + 1))
        assert codec.decode_fluid_pressure(raws[-1]) == values[-1]
        assert codec.decode_stamp_ns(raws[-1]) == k * 10**9 + 7
    np.testing.assert_array_equal(decode_values(FLUID_PRESSURE, raws), values)
    f64 = [bytes(TYPESTORE.serialize_cdr(Float64(data=v), FLOAT64, little_endian=le))
           for v, le in ((1.5, False), (-2.0, True))]
    np.testing.assert_array_equal(decode_values(FLOAT64, f64), [1.5, -2.0])
    assert [codec.decode_float64(r) for r in f64] == [1.5, -2.0]
    with pytest.raises(ValueError, match='too short'):
        decode_values(FLUID_PRESSURE, [raws[0][:-9]])


def test_round_trip_and_rclpy_agrees(tmp_path):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import FluidPressure
    from std_msgs.msg import Float64

    series = _series()
    path = write_rig_bag(tmp_path / 'rig', series)
    topics = bag_topics(path)
    assert topics == {absolute(c.topic): c.msgtype for c in channels(4)}
    back = read_rig_series(path, 4)
    np.testing.assert_allclose(back.t_s, series.t_s, atol=1e-9)
    np.testing.assert_array_equal(back.matrix, series.matrix)
    assert back.start_ns == series.start_ns
    seen = 0
    for topic, msgtype, t_ns, raw in iter_raw(path):
        cls = FluidPressure if msgtype == FLUID_PRESSURE else Float64
        msg = deserialize_message(raw, cls)
        if msgtype == FLUID_PRESSURE:
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t_ns
        seen += 1
    assert seen == series.matrix.size


def test_zero_order_hold_takes_latest_at_or_before():
    out = zero_order_hold(np.array([100, 200, 300]), np.array([1.0, 2.0, 3.0]),
                          np.array([50, 100, 199, 200, 1000]))
    np.testing.assert_array_equal(out, [np.nan, 1.0, 1.0, 2.0, 3.0])


def test_missing_bag_and_missing_topic(tmp_path):
    with pytest.raises(BagError, match='bag not found'):
        read_rig_series(tmp_path / 'nope', 4)
    path = write_rig_bag(tmp_path / 'rig', _series(n_annulus=3))
    with pytest.raises(BagError, match='/rig/downhole/annulus_pressure_4 is not in the bag'):
        read_rig_series(path, 4)


def test_remap(tmp_path):
    series = _series(n_annulus=1)
    path = tmp_path / 'rig'
    with BagWriter(path) as bag:
        chans = channels(1)
        names = ['/well7/' + c.topic.split('/')[-1] for c in chans]
        stamps = series.start_ns + np.round(series.t_s * 1e9).astype(np.int64)
        for c, name in zip(chans, names):
            bag.add_connection(name, c.msgtype)
        for j, (c, name) in enumerate(zip(chans, names)):
            raws = encode_values(c.msgtype, stamps, series.matrix[:, j])
            for t, raw in zip(stamps, raws):
                bag.write_raw(name, int(t), raw)
    remap = {c.topic: name for c, name in zip(chans, names)}
    back = read_rig_series(path, 1, remap=remap)
    np.testing.assert_array_equal(back.matrix, series.matrix)


def test_multiarray_prefix_matches_typestore():
    labels = ('theta_d', 'theta_b', 'theta_a', 'delta_q_m3_s', 't')
    for n_values in (len(labels),):
        values = np.arange(n_values, dtype=float) * 1.5 - 2.0
        raw = multiarray_prefix(labels) + values.astype('<f8').tobytes()
        msg = TYPESTORE.deserialize_cdr(raw, FLOAT64_MULTI_ARRAY)
        assert msg.layout.dim[0].label == ','.join(labels)
        assert msg.layout.dim[0].size == len(labels)
        np.testing.assert_array_equal(msg.data, values)
        assert bytes(TYPESTORE.serialize_cdr(msg, FLOAT64_MULTI_ARRAY)) == raw


def test_diagnosis_bag_round_trip(tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray

    labels = ('theta_a', 'delta_q_m3_s')
    t_s = np.arange(20) * 0.1
    values = np.column_stack([1 + t_s, -t_s])
    status = Status(level=2, name='packoff_monitor/incident', message='PACK-OFF',
                    hardware_id='packoff_monitor', values=(('incident', 'pack_off'),))
    path = write_diagnosis_bag(
        tmp_path / 'diag', start_ns=10**18, t_s=t_s, labels=labels, values=values,
        magnitude=(t_s, 2e5 * t_s), alarms=[(0.5, status)], locations=[],
        diagnostics=[(1.0, [status, status])])
    topics = bag_topics(path)
    assert topics['/packoff/alarm'] == DIAGNOSTIC_ARRAY
    rows = []
    for topic, _, t_ns, raw in iter_raw(path):
        if topic == '/packoff/estimates':
            msg = deserialize_message(raw, Float64MultiArray)
            assert msg.layout.dim[0].label == 'theta_a,delta_q_m3_s'
            rows.append(list(msg.data))
        elif topic == '/packoff/alarm':
            msg = deserialize_message(raw, DiagnosticArray)
            assert t_ns == 10**18 + 500_000_000
            assert msg.status[0].level == b'\x02'
            assert msg.status[0].values[0].value == 'pack_off'
    np.testing.assert_array_equal(rows, values)


def _long_series(n=30000, n_annulus=4):
    rng = np.random.default_rng(SEED + 1)
    return RigSeries(t_s=np.arange(n) * 0.1,
                     matrix=rng.uniform(1e5, 1e7, size=(n, 8 + n_annulus)),
                     start_ns=10**18)


@pytest.fixture(scope='module')
def long_bag(tmp_path_factory):
    """Write a 25 min series (165 000 messages, 10 MCAP chunks); return (series, bag)."""
    series = _long_series(n=15000)
    path = write_rig_bag(tmp_path_factory.mktemp('long') / 'rig', series, frame_id='rig_floor')
    return series, path


def test_indexed_fast_read_equals_rosbags_iteration(long_bag):
    series, path = long_bag
    topics = {absolute(c.topic): c.msgtype for c in channels(4)}
    fast, start_fast, _ = read_channels(path, topics, fast=True)
    slow, start_slow, _ = read_channels(path, topics, fast=False)
    assert start_fast == start_slow == series.start_ns
    for t in topics:
        np.testing.assert_array_equal(fast[t].log_time_ns, slow[t].log_time_ns)
        np.testing.assert_array_equal(fast[t].values, slow[t].values)
    assert _fast_read(path, topics, None) is not None  # the index path was taken


def test_truncated_bag_is_read_up_to_the_damage(long_bag, tmp_path):
    series, written = long_bag
    path = Path(shutil.copytree(written, tmp_path / 'rig'))     # damaged here, not the original
    mcap = next(path.glob('*.mcap'))
    size = mcap.stat().st_size
    with open(mcap, 'r+b') as fh:
        fh.truncate(size // 2)
    with pytest.raises(BagError, match='cannot open bag'):
        read_rig_series(path, 4)
    got = read_rig_series(path, 4, stop_on_damage=True)
    assert 'damaged' in got.damage and 'read up to log time' in got.damage
    n = len(got.series)
    assert 0.3 * len(series) < n < 0.6 * len(series)
    np.testing.assert_array_equal(got.series.matrix, series.matrix[:n])


def test_corrupt_and_empty_bags(tmp_path):
    path = write_rig_bag(tmp_path / 'rig', _long_series(n=300))
    mcap = next(path.glob('*.mcap'))
    data = bytearray(mcap.read_bytes())
    data[:8] = b'not-mcap'
    mcap.write_bytes(bytes(data))
    for stop_on_damage in (False, True):
        with pytest.raises(BagError) as err:
            read_rig_series(path, 4, stop_on_damage=stop_on_damage)
        assert str(path) in str(err.value) and '\n' not in str(err.value)
    empty = tmp_path / 'empty'
    empty.mkdir()
    with pytest.raises(BagError, match='cannot open bag'):
        read_rig_series(empty, 4)


def _typestore_diagnostic_array(stamp_ns, statuses):
    types = TYPESTORE.types
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    header = types['std_msgs/msg/Header'](
        stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec), frame_id='')
    kv = types['diagnostic_msgs/msg/KeyValue']
    status = [types['diagnostic_msgs/msg/DiagnosticStatus'](
        level=s.level, name=s.name, message=s.message, hardware_id=s.hardware_id,
        values=[kv(key=k, value=v) for k, v in s.values]) for s in statuses]
    return types[DIAGNOSTIC_ARRAY](header=header, status=status)


@pytest.mark.parametrize('statuses', [
    [],
    [Status(0, '', '', '', ())],
    [Status(2, 'packoff_monitor/incident',
            'PACK-OFF in annulus segment 2 (1980–1230 m), +2.9 bar; still growing', 'rig',
            (('incident', 'pack_off'), ('segment', '2'), ('magnitude_pa', '290000.0')))],
    [Status(level, f'packoff_monitor/input/p{level}', 'µ' * level, 'h' * (3 - level),
            tuple((f'k{j}', 'v' * j) for j in range(level + 1))) for level in range(4)],
])
def test_diagnostic_array_encoder_equals_rosbags_serialiser(statuses):
    """Our DiagnosticArray bytes are rosbags' own, for odd string lengths and UTF-8."""
    for stamp_ns in (0, 1_700_000_000_123_456_789):
        ours = codec.encode_diagnostic_array(stamp_ns, statuses)
        theirs = TYPESTORE.serialize_cdr(_typestore_diagnostic_array(stamp_ns, statuses),
                                         DIAGNOSTIC_ARRAY)
        assert ours == bytes(theirs)
        back = TYPESTORE.deserialize_cdr(ours, DIAGNOSTIC_ARRAY)
        assert [(s.level, s.name, s.message) for s in back.status] == [
            (s.level, s.name, s.message) for s in statuses]


def _random_texts(rng, m, letters='abcµ–xyz'):
    """Texts of 0-8 characters, some multi-byte in UTF-8 (odd and even byte lengths)."""
    return [''.join(rng.choice(list(letters), size=int(rng.integers(0, 9)))) for _ in range(m)]


def test_diagnostic_arrays_in_bulk_equal_rosbags_serialiser():
    """Many messages at once: each one's bytes are rosbags' own for that message alone.

    Levels, texts and a key some messages leave out change from message to
    message (the padding before every uint32 with them); one status stays the
    same throughout (encoded as one run).
    """
    from packoff_monitor.bag.codec import encode_diagnostic_arrays, StatusColumns

    rng = np.random.default_rng(SEED)
    m = 60
    levels = rng.integers(0, 4, m)
    texts, values = _random_texts(rng, m), _random_texts(rng, m)
    present = rng.random(m) < 0.5
    stamps = 1_700_000_000_000_000_000 + rng.integers(0, 10**12, m)
    cols = [StatusColumns('packoff_monitor/observer/input/rig/pump_pressure', 'rig', levels,
                          texts, (('topic', '/rig/pump_pressure', None), ('v', values, None),
                                  ('age_s', values[::-1], present), ('qos', 'ok', None))),
            StatusColumns('packoff_monitor/detector/sensors', '', np.zeros(m, int),
                          'all annulus sensors in use', (('annulus_sensors_out', '', None),))]
    ours = encode_diagnostic_arrays(stamps, cols)
    assert len(set(ours)) == m
    for i in range(m):
        kv = (('topic', '/rig/pump_pressure'), ('v', values[i]))
        kv += (('age_s', values[::-1][i]),) if present[i] else ()
        statuses = [Status(int(levels[i]), cols[0].name, texts[i], 'rig', kv + (('qos', 'ok'),)),
                    Status(0, cols[1].name, cols[1].message, '', (('annulus_sensors_out', ''),))]
        theirs = TYPESTORE.serialize_cdr(_typestore_diagnostic_array(stamps[i], statuses),
                                         DIAGNOSTIC_ARRAY)
        assert ours[i] == bytes(theirs), i
        assert codec.encode_diagnostic_array(stamps[i], statuses) == ours[i]


def test_diagnostics_of_a_list_are_encoded_in_order():
    """Messages of different statuses, mixed: each keeps its bytes and its place."""
    from packoff_monitor.bag.write import diagnostics_cdr

    rng = np.random.default_rng(SEED + 2)
    items = []
    for i in range(40):
        kind = int(rng.integers(0, 3))
        statuses = [Status(kind, f'status/{kind}', t, 'rig',
                           tuple((f'k{j}', v) for j, v in enumerate(_random_texts(rng, kind))))
                    for t in _random_texts(rng, 1 + kind)]
        items.append((0.5 * i, statuses))
    got = diagnostics_cdr(10**18, items)
    assert [t for t, _ in got] == [10**18 + 500_000_000 * i for i in range(40)]
    assert [raw for _, raw in got] == [codec.encode_diagnostic_array(t, s)
                                       for t, (_, s) in zip((t for t, _ in got), items)]


def test_writing_many_at_once_gives_the_same_bag(tmp_path):
    """write_raw_many writes the file write_raw writes one message at a time, byte for byte.

    Enough messages of varying lengths for several 1 MiB chunks (and a chunk
    closed in the middle of a call).
    """
    rng = np.random.default_rng(SEED + 3)
    n = 9_000
    t_ns = (10**18 + np.cumsum(rng.integers(1, 10**8, n))).tolist()
    datas = [bytes(rng.integers(0, 256, int(k), dtype=np.uint8)) for k in
             rng.integers(20, 300, n)]
    rows = rng.integers(0, 256, (n, 12), dtype=np.uint8)
    files = []
    for name, many in (('one', False), ('many', True)):
        with BagWriter(tmp_path / name / 'bag') as bag:   # one file name: it is in the file
            bag.add_connection('/a', FLOAT64)
            bag.add_connection('/b', FLOAT64)
            bag.add_connection('/c', FLOAT64)             # messages of one length, as rows
            if many:
                bag.write_raw_many('/c', t_ns[:n // 2], rows[:n // 2])
            else:
                for t, row in zip(t_ns[:n // 2], rows[:n // 2]):
                    bag.write_raw('/c', t, row.tobytes())
            for topic, part in (('/a', slice(0, n // 3)), ('/b', slice(n // 3, n)),
                                ('/a', slice(n // 3, n))):
                if many:
                    bag.write_raw_many(topic, t_ns[part], datas[part])
                else:
                    for t, d in zip(t_ns[part], datas[part]):
                        bag.write_raw(topic, t, d)
        files.append([(tmp_path / name / 'bag' / f).read_bytes()
                      for f in ('bag.mcap', 'metadata.yaml')])
    assert len(files[0][0]) > 2 * 2**20 and files[0] == files[1]
    got = [(topic, t, raw) for topic, _, t, raw in iter_raw(tmp_path / 'many' / 'bag')]
    assert len(got) == n + n - n // 3 + n // 2
