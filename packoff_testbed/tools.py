"""Running the package's command-line tools from tests and benchmarks."""

import os
from pathlib import Path
import subprocess
import sys

REPO = Path(__file__).resolve().parents[1]


def run_tool(*args, timeout: float = 600.0) -> subprocess.CompletedProcess:
    """Run ``python -m packoff_monitor ARGS`` from the repo root to completion.

    Figures are drawn with the Agg backend; stdout and stderr are captured as text.
    """
    env = dict(os.environ, MPLBACKEND='Agg')
    return subprocess.run([sys.executable, '-m', 'packoff_monitor', *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=str(REPO),
                          env=env)
