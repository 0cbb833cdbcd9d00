"""The offline review of rig bags, one bag a job (``python -m packoff_monitor review``).

Modules (ROS-free; the bag layer is the only one that touches rosbags):

bags
    Which bags a review gets (a folder is searched) and the output folder of
    each (the shortest distinct path suffix).
job
    :func:`~.job.review_one`: the whole review of one bag, a picklable job
    that a process pool or a Dask worker runs as it is; its result
    :class:`~.job.BagResult` carries the events, the warnings and the inputs
    summary, or the one line of why the bag failed.
baselines
    Where the baseline comes from (an interval, ``auto``, a baseline file, a
    fault-free bag) and the check before it is used
    (:mod:`packoff_monitor.core.baseline_check`).
messages
    The output topics of the nodes, built from the batch run for ``diagnosis.mcap``.
summary
    ``events.jsonl`` records, ``summary.json`` / ``summary.csv``, the table on stdout.
inputs
    The inputs summary of a bag: topics, rates, gaps, screened samples.
"""
