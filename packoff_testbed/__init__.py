"""Test and benchmark support for packoff_monitor: not part of the installed product.

The evaluation harness (:mod:`packoff_testbed.evaluation`), the harness that runs the
nodes as processes over DDS (:mod:`packoff_testbed.node_harness`) and the helpers the
benchmarks share (:mod:`packoff_testbed.bench_support`). ``setup.py`` leaves this
package out, so nothing of it lands on a rig; in the project's virtual environment the
repo root is on ``sys.path`` (the ``.pth`` file ``make`` writes), so tests and
``bench/`` scripts import it by name.
"""
