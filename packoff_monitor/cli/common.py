"""Helpers shared by the command-line tools: remapping, errors, progress."""

import os
import sys
import time

from packoff_monitor.errors import PackoffError


def add_remap_argument(parser) -> None:
    """Add ``--remap FROM:=TO`` (repeatable, as ``ros2 run ... -r``) and ``--remap-file``."""
    parser.add_argument('--remap', action='append', default=[], metavar='FROM:=TO',
                        help='read topic TO of the bag where the default topic FROM is '
                             'expected, e.g. rig/pump_flow:=/well7/mud_pump_flow')
    parser.add_argument('--remap-file', metavar='FILE',
                        help='YAML mapping of default topics to the topics of the bag '
                             '(FROM: TO, one a line); --remap entries override it')


def load_remaps(items, path, n_annulus: int) -> dict:
    """Return the remapping of ``--remap-file`` and ``--remap`` (which wins), FROM checked.

    Every FROM must be an input topic of a well with ``n_annulus`` annulus
    sensors (relative or absolute, docs/interface.md "Input topics"): a typo
    would otherwise leave the default topic in force without a word.

    Raises
    ------
    PackoffError
        One line naming the file (and key) or the ``--remap`` item.
    """
    from packoff_monitor.rig import channels

    out = {}
    if path:
        import yaml

        p = os.fspath(path)
        try:
            with open(p, encoding='utf-8') as fh:
                raw = yaml.safe_load(fh)
        except FileNotFoundError:
            raise PackoffError(f'{p}: remap file not found (--remap-file)') from None
        except (OSError, yaml.YAMLError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise PackoffError(f'{p}: cannot read the remap file ({first})') from None
        if not isinstance(raw, dict):
            raise PackoffError(f'{p}: a remap file is a mapping of FROM: TO topics')
        for k, v in raw.items():
            if not isinstance(k, str) or not isinstance(v, str) or not k or not v:
                raise PackoffError(f'{p}: key {k!r}: expected a topic name FROM: a topic '
                                   'name TO')
            out[k] = v
        where = {k: f'{p}: key {k!r}' for k in out}
    else:
        where = {}
    cli = parse_remaps(items)
    out.update(cli)
    where.update({k: f'--remap {k}:={v}' for k, v in cli.items()})
    known = [c.topic for c in channels(n_annulus)]
    for k in out:
        if k.lstrip('/') not in known:
            raise PackoffError(f'{where[k]}: {k} is not an input topic of this well; '
                               f'FROM is one of {", ".join(known)}')
    return out


def parse_remaps(items) -> dict:
    """Turn ``['a:=b', ...]`` into ``{'a': 'b'}``; a malformed item is a PackoffError."""
    out = {}
    for item in items:
        src, sep, dst = item.partition(':=')
        if not sep or not src or not dst:
            raise PackoffError(f'--remap {item!r}: expected FROM:=TO')
        out[src] = dst
    return out


def invocation(name: str, argv0=None) -> str:
    """How executable ``name`` was started, for its usage line.

    ``ros2 run packoff_monitor NAME`` for the colcon-installed script
    (``.../lib/packoff_monitor/NAME``), ``python -m packoff_monitor NAME`` in
    the virtual environment (``__main__`` sets ``argv[0]`` to
    ``packoff_monitor NAME``), otherwise the script's own name.
    """
    argv0 = (sys.argv[0] if sys.argv else '') if argv0 is None else argv0
    if argv0.startswith('packoff_monitor ') or argv0.endswith('__main__.py'):
        return f'python -m packoff_monitor {name}'
    parent = os.path.basename(os.path.dirname(argv0))
    if parent == 'packoff_monitor' and os.path.basename(argv0) == name:
        return f'ros2 run packoff_monitor {name}'
    return os.path.basename(argv0) or name


def fail(exc: Exception, prog: str = '') -> int:
    """Print ``exc`` as one line on stderr and return exit code 1."""
    name = prog or (sys.argv[0].split()[-1] if sys.argv and sys.argv[0] else 'packoff_monitor')
    print(f'{name}: error: {exc}', file=sys.stderr)
    return 1


class Progress:
    """A progress bar on stderr: redrawn in place on a terminal, a line per 10 % otherwise."""

    def __init__(self, label: str, *, stream=None, enabled: bool = True):
        """Start a bar named ``label``."""
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = hasattr(self.stream, 'isatty') and self.stream.isatty()
        self._last = -1
        self._t0 = time.monotonic()

    def __call__(self, fraction: float) -> None:
        """Show ``fraction`` (0-1) done."""
        if not self.enabled:
            return
        pct = int(max(0.0, min(1.0, fraction)) * 100)
        step = 1 if self.tty else 10
        if pct // step == self._last // step and pct != 100:
            return
        if pct == self._last:
            return
        self._last = pct
        width = 30
        filled = width * pct // 100
        text = (f'{self.label} [{"#" * filled}{"." * (width - filled)}] {pct:3d}% '
                f'{time.monotonic() - self._t0:6.1f} s')
        if self.tty:
            self.stream.write('\r' + text + ('\n' if pct == 100 else ''))
        else:
            self.stream.write(text + '\n')
        self.stream.flush()
