"""``python -m packoff_monitor NAME [ARGS]``: run one of the package's executables."""

import importlib
import sys

#: Executable name -> (module, function); the same table as setup.py's entry points.
EXECUTABLES = {
    'observer': ('packoff_monitor.ros.observer_node', 'main'),
    'detector': ('packoff_monitor.ros.detector_node', 'main'),
    'play': ('packoff_monitor.cli.play', 'main'),
    'review': ('packoff_monitor.cli.review', 'main'),
    'calibrate': ('packoff_monitor.cli.calibrate', 'main'),
    'simulate': ('packoff_monitor.cli.simulate', 'main'),
}

USAGE = 'usage: python -m packoff_monitor {' + ','.join(EXECUTABLES) + '} [ARGS ...]'


def main(argv=None) -> int:
    """Dispatch to the executable named by the first argument."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ('-h', '--help'):
        print(USAGE)
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in EXECUTABLES:
        print(f'packoff_monitor: unknown executable {name!r}\n{USAGE}', file=sys.stderr)
        return 2
    module, func = EXECUTABLES[name]
    sys.argv = [f'packoff_monitor {name}'] + rest
    try:
        entry = getattr(importlib.import_module(module), func)
    except ModuleNotFoundError as exc:
        if exc.name != module:
            raise
        print(f'packoff_monitor {name}: not built yet in this version', file=sys.stderr)
        return 3
    result = entry(rest) if name not in ('observer', 'detector') else entry()
    return int(result or 0)


if __name__ == '__main__':
    sys.exit(main())
