"""A content-addressed cache of the evaluation's simulated runs (test support, not the product).

Simulating a run costs about 30 s of CPU per simulated hour (the physics at
10 Hz), several times what the product's screen, observer and detectors cost
on it. An evaluation after a change to the product re-simulates the same
wells and operations, so :func:`simulate_cached` keeps each result under a key
of everything it depends on: the scenario dict, the well, and the source of
the simulator (``packoff_monitor/sim`` and the modules it imports from the
package: ``well.py``, ``rig.py``, ``text.py``, ``errors.py``). A change to any
of them gives other keys; a file that cannot be read is simulated again.

The cache is used when ``bench/evaluate.py --sim-cache DIR`` or the
environment variable :data:`CACHE_ENV` names a directory; otherwise
:func:`simulate_cached` is :func:`packoff_monitor.sim.simulate`.
"""

from functools import lru_cache
import hashlib
import json
import os
from pathlib import Path
import pickle

from packoff_monitor.sim import scenario_from_dict, simulate

#: The environment variable naming the cache directory (read in every worker process).
CACHE_ENV = 'PACKOFF_SIM_CACHE'

_PACKAGE = Path(__file__).resolve().parents[1] / 'packoff_monitor'
_SOURCES = ('sim/*.py', 'well.py', 'rig.py', 'text.py', 'errors.py')


@lru_cache(maxsize=1)
def simulator_digest() -> str:
    """Return the SHA-256 of the simulator's source files, in a fixed order."""
    h = hashlib.sha256()
    for pattern in _SOURCES:
        for path in sorted(_PACKAGE.glob(pattern)):
            h.update(path.relative_to(_PACKAGE).as_posix().encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def run_key(raw: dict, source: str, well) -> str:
    """Return the cache key of simulating scenario ``raw`` (named ``source``) on ``well``."""
    text = '\n'.join((json.dumps(raw, sort_keys=True, default=repr), source, repr(well)))
    return hashlib.sha256((text + '\n' + simulator_digest()).encode()).hexdigest()


def simulate_cached(raw: dict, source: str, well, cache_dir=None):
    """Return ``simulate(scenario_from_dict(raw, source=source, well=well))``, cached.

    ``cache_dir``: the cache directory (default: :data:`CACHE_ENV`, if set;
    neither: no cache). Results are written atomically (a temporary file
    renamed), so parallel workers and an interrupted run leave no partial file.
    """
    cache_dir = cache_dir or os.environ.get(CACHE_ENV)
    if not cache_dir:
        return simulate(scenario_from_dict(raw, source=source, well=well))
    path = Path(cache_dir) / f'{run_key(raw, source, well)}.pkl'
    try:
        with open(path, 'rb') as fh:
            return pickle.load(fh)
    except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ImportError):
        pass
    result = simulate(scenario_from_dict(raw, source=source, well=well))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f'.{os.getpid()}.tmp')
    with open(tmp, 'wb') as fh:
        pickle.dump(result, fh, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)
    return result
