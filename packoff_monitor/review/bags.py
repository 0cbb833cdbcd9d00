"""Which bags a review reads, and where each one's outputs go (docs/interface.md, "review").

A BAG argument is a rosbag2 bag (a directory holding ``metadata.yaml``, or
``*.mcap`` / ``*.db3`` storage files), a bare storage file (``x.mcap``,
``x.db3``), or a folder that holds bags anywhere below it: the folder is
searched, a bag's own directory is not searched further, and the review's
output directory is left out (it holds ``diagnosis.mcap`` files).

Each bag's outputs go to ``DIR/<suffix>/``, where the suffix is the shortest
trailing part of the bag's path that no other bag of the same review shares:
``day1/incident`` and ``day2/incident`` go to ``DIR/day1/incident/`` and
``DIR/day2/incident/``, a lone ``incident`` to ``DIR/incident/``. A bare
storage file is named without its extension.
"""

import os
from pathlib import Path

from packoff_monitor.errors import PackoffError

#: Suffixes of the rosbag2 storage files.
STORAGE_SUFFIXES = ('.mcap', '.db3')


def is_bag_dir(path: Path) -> bool:
    """Tell whether ``path`` is a bag directory (``metadata.yaml`` or storage files)."""
    if not path.is_dir():
        return False
    if (path / 'metadata.yaml').is_file():
        return True
    return any(p.suffix in STORAGE_SUFFIXES and p.is_file() for p in path.iterdir())


def _inside(path: Path, parent: Path | None) -> bool:
    if parent is None:
        return False
    try:
        path.relative_to(parent)
    except ValueError:
        return False
    return True


def search_folder(folder: Path, exclude: Path | None = None) -> list:
    """Return the bags below ``folder``, in path order (not below ``exclude``).

    A bag directory is not searched further. Bare storage files in a folder
    that is not a bag directory cannot be there: such a folder is a bag.
    """
    found = []
    for root, dirs, _ in os.walk(folder):
        here = Path(root)
        dirs.sort()
        keep = []
        for d in dirs:
            p = here / d
            if _inside(p.resolve(), exclude):
                continue
            if is_bag_dir(p):
                found.append(p)
            else:
                keep.append(d)
        dirs[:] = keep
    return found


def find_bags(args, exclude=None) -> tuple:
    """Expand the BAG arguments into bags.

    Parameters
    ----------
    args : sequence of path-like
        As given on the command line.
    exclude : path-like or None
        A directory never searched (the review's output directory).

    Returns
    -------
    bags : list of Path
        In the order given, a folder's bags in path order; a bag given twice
        is kept once.
    notes : list of str
        One line per folder searched (how many bags it held).

    Raises
    ------
    PackoffError
        A folder that holds no bag (one line naming it). A path that does not
        exist is kept: reviewing it reports "bag not found" for that bag.
    """
    exclude = None if exclude is None else Path(exclude).resolve()
    bags, notes, seen = [], [], set()
    for arg in args:
        p = Path(arg)
        if p.is_dir() and not is_bag_dir(p):
            inner = search_folder(p, exclude)
            if not inner:
                raise PackoffError(f'{p}: a folder that holds no bag (no directory with a '
                                   'metadata.yaml or an .mcap / .db3 file below it)')
            notes.append(f'{p}: {len(inner)} bag(s) found')
        else:
            inner = [p]
        for b in inner:
            key = b.resolve() if b.exists() else b.absolute()
            if key in seen:
                continue
            seen.add(key)
            bags.append(b)
    return bags, notes


def _parts(bag: Path) -> tuple:
    """Path components of ``bag`` (absolute), the last without a storage suffix."""
    p = bag.resolve() if bag.exists() else bag.absolute()
    parts = list(p.parts[1:]) or ['bag']
    if p.suffix in STORAGE_SUFFIXES and not p.is_dir():
        parts[-1] = p.stem
    return tuple(parts)


def output_names(bags) -> list:
    """Return each bag's output folder under DIR: its shortest distinct path suffix.

    Suffixes are lengthened, for the bags that share one, until every bag has
    its own and no bag's folder lies inside another's (``x`` and ``x/y``).

    Returns
    -------
    list of str
        Relative POSIX paths, one per bag, in order.
    """
    parts = [_parts(Path(b)) for b in bags]
    k = [1] * len(parts)
    while True:
        names = [p[-n:] for p, n in zip(parts, k)]
        grow = set()
        for i, a in enumerate(names):
            for j, b in enumerate(names):
                if i != j and b[:len(a)] == a:
                    # Same name, or a's folder would hold b's: lengthen both.
                    grow.update((i, j))
        grow = {i for i in grow if k[i] < len(parts[i])}
        if not grow:
            return ['/'.join(n) for n in names]
        for i in grow:
            k[i] += 1
