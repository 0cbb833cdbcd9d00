"""Benchmark: ``review`` of a 24 h, 10 Hz bag against merely reading that bag.

Run from the repo root (``make bench`` runs every bench)::

    .venv/bin/python bench/bench_review.py [--hours 24] [--keep DIR]

In one run, on the same bag:

1. rosbags iterating the bag's raw messages (``Reader.messages()``);
2. rosbags iterating and deserialising every message (``deserialize_cdr``);
3. the whole ``review`` command (events, report.png, diagnosis.mcap), as a
   separate process;
4. the core alone per sample: observer and detector on the sampled series;
5. side by side, the bag layer's reading of the rig values through the MCAP
   index (``packoff_monitor.bag.read.read_channels``: records read by the
   ``mcap`` library, message indexes and values by numpy), the same with
   ``mcap``'s own message index records (``mcap.records.MessageIndex``, a
   Python tuple per message), and ``mcap``'s message iteration
   (``SeekingReader.iter_messages``) against rosbags' (1).

The bag: one hour of the simulator's fault-free paper well at 1000 L/min,
repeated with fresh seeded noise (0.001 x mean) to the asked length, and
written with the project's bag writer (11 topics, 10 Hz). The calibration
comes from the bundled ``bags/calibration_sweep``. Figures are wall-clock
seconds on whatever machine runs it: compare the ratios, which hold better
across machines than absolute times.
"""

import argparse
import contextlib
from pathlib import Path
import shutil
import subprocess
import sys
import tempfile
import time
from unittest import mock

from packoff_monitor.bag.read import read_channels
from packoff_monitor.bag.series import read_rig_series
from packoff_monitor.bag.topics import absolute
from packoff_monitor.bag.typestore import TYPESTORE
from packoff_monitor.core.hydraulics import Calibration, HydraulicsModel
from packoff_monitor.rig import channels
from packoff_monitor.well import load_well
from packoff_testbed.bench_support import make_bag, WELL

REPO = Path(__file__).resolve().parents[1]


def time_raw(path) -> tuple:
    """Seconds for rosbags to iterate every raw message; message count."""
    from rosbags.rosbag2 import Reader
    t0 = time.perf_counter()
    n = 0
    with Reader(path) as reader:
        for _ in reader.messages():
            n += 1
    return time.perf_counter() - t0, n


def time_deserialise(path) -> float:
    """Seconds for rosbags to iterate and deserialise every message."""
    from rosbags.rosbag2 import Reader
    t0 = time.perf_counter()
    with Reader(path) as reader:
        for conn, _, raw in reader.messages():
            TYPESTORE.deserialize_cdr(raw, conn.msgtype)
    return time.perf_counter() - t0


def time_mcap_iteration(path) -> float:
    """Seconds for the ``mcap`` library to iterate every raw message (no decoding)."""
    from mcap.reader import make_reader
    t0 = time.perf_counter()
    for f in sorted(Path(path).glob('*.mcap')):
        with open(f, 'rb') as fh:
            for _ in make_reader(fh).iter_messages(log_time_order=False):
                pass
    return time.perf_counter() - t0


def time_gather(path, *, mcap_message_index: bool = False) -> float:
    """Seconds to read the rig values through the MCAP index, as ``review`` does.

    With ``mcap_message_index``, the message index records are parsed by
    ``mcap.records.MessageIndex`` instead of numpy (the alternative measured).
    """
    from mcap.data_stream import ReadDataStream
    from mcap.records import MessageIndex
    import numpy as np
    from packoff_monitor.bag import mcap_index

    def by_mcap(self, offset, records):
        self._fh.seek(offset + mcap_index.RECORD_PREFIX_BYTES)
        entries = MessageIndex.read(ReadDataStream(self._fh)).records
        pairs = np.array(entries, dtype=np.int64).reshape(-1, 2)
        return mcap_index.MessageEntries(pairs[:, 0], pairs[:, 1])

    topics = {absolute(c.topic): c.msgtype for c in channels(load_well(WELL).n_annulus)
              if c.key != 'mpd_setpoint_pa'}     # the bench bag has no MPD set point
    patch = (mock.patch.object(mcap_index.IndexedFile, '_message_index', by_mcap)
             if mcap_message_index else contextlib.nullcontext())
    with patch:
        t0 = time.perf_counter()
        _, _, damage = read_channels(path, topics)
        dt = time.perf_counter() - t0
    assert damage is None
    return dt


def time_review(path, cal, out) -> float:
    """Wall seconds of the whole ``review`` command in a fresh process."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, '-m', 'packoff_monitor', 'review', str(path),
                           '--well', str(WELL), '--calibration', str(cal), '--out', str(out),
                           '--quiet'], cwd=REPO, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f'review failed: {proc.stderr.strip()}')
    return dt


def time_core(path, cal) -> tuple:
    """Core seconds per sample: observer + detector batch runs, and the parts."""
    from packoff_monitor.core.baseline import learn_baseline
    from packoff_monitor.core.detector import Detector, DetectorConfig
    from packoff_monitor.core.observer import AdaptiveObserver, ObserverConfig

    well = load_well(WELL)
    model = HydraulicsModel(well, cal)
    series = read_rig_series(path, well.n_annulus)
    t0 = time.perf_counter()
    est = AdaptiveObserver(model, ObserverConfig()).run(series)
    t1 = time.perf_counter()
    base = learn_baseline(est, 300.0, 2400.0, DetectorConfig())
    det = Detector(model, DetectorConfig(), base)
    t2 = time.perf_counter()
    det.run(est)
    t3 = time.perf_counter()
    n = len(series)
    return n, (t1 - t0) / n, (t3 - t2) / n


def main() -> int:
    """Run the benchmark and print its table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--hours', type=float, default=24.0)
    ap.add_argument('--keep', help='directory to keep (and reuse) the bag in')
    args = ap.parse_args()
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix='packoff_bench_'))
    work.mkdir(parents=True, exist_ok=True)
    bag = work / f'nominal_{args.hours:g}h'
    cal_path = work / 'cal.yaml'
    try:
        if not bag.exists():
            t0 = time.perf_counter()
            n_msgs = make_bag(bag, args.hours)
            print(f'wrote {bag} ({n_msgs} messages) in {time.perf_counter() - t0:.1f} s')
        if not cal_path.exists():
            subprocess.run([sys.executable, '-m', 'packoff_monitor', 'calibrate',
                            str(REPO / 'bags' / 'calibration_sweep'), '--well', str(WELL),
                            '--out', str(cal_path), '--no-plot'], cwd=REPO, check=True,
                           capture_output=True)
        cal = Calibration.load(cal_path)
        raw_s, n_msgs = time_raw(bag)
        des_s = time_deserialise(bag)
        out = work / 'review_out'
        shutil.rmtree(out, ignore_errors=True)
        rev_s = time_review(bag, cal_path, out)
        n, obs_s, det_s = time_core(bag, cal)
        gather_s = time_gather(bag)
        gather_mi_s = time_gather(bag, mcap_message_index=True)
        mcap_s = time_mcap_iteration(bag)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    print(f'bag: {args.hours:g} h at 10 Hz, {n_msgs} messages, {n} samples')
    print(f'{"step":<44}{"seconds":>10}{"x raw":>8}')
    for name, sec in (('rosbags: iterate raw messages', raw_s),
                      ('rosbags: iterate + deserialise', des_s),
                      ('review (whole command, all outputs)', rev_s),
                      ('mcap: iterate raw messages', mcap_s),
                      ('bag layer: rig values through the index', gather_s),
                      ('  the same, mcap MessageIndex records', gather_mi_s)):
        print(f'{name:<44}{sec:>10.1f}{sec / raw_s:>8.2f}')
    print(f'core per sample: observer {obs_s * 1e6:.1f} us, detector {det_s * 1e6:.1f} us, '
          f'total {(obs_s + det_s) * 1e6:.1f} us')
    return 0


if __name__ == '__main__':
    sys.exit(main())
