"""The bag layer: rosbag2 (MCAP) bags; the only package that imports rosbags and mcap.

Modules (import the one you need; this package imports none of them, so that
the observer node can use :mod:`.codec` without loading rosbags):

codec
    The CDR layouts of FluidPressure, Float64 and Float64MultiArray: bulk
    (numpy) and one-message (struct) encoding and decoding. ROS-free.
mcap_index
    MCAP records and chunk indexes, read with the ``mcap`` library; the
    message indexes with numpy; damaged files walked from their start.
read
    :func:`~.read.bag_topics`, :func:`~.read.bag_start_ns`,
    :func:`~.read.iter_raw`, :func:`~.read.read_channels` (the bulk gather,
    the rosbags fallback, damaged and truncated bags), :class:`~.read.ChannelData`.
series
    :func:`~.series.read_rig_series`: a bag's rig channels sampled on the
    pipeline's grid by :mod:`packoff_monitor.core.sampling`'s rule.
write
    :class:`~.write.BagWriter`, :func:`~.write.write_rig_bag`,
    :func:`~.write.write_diagnosis_bag`.
typestore, topics, errors
    The Jazzy typestore; absolute topic names; :class:`~.errors.BagError`
    and the internal :class:`~.errors.IndexUnusable`.
"""
