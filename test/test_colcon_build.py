"""The package builds with colcon and installs where ``ros2 run`` looks for it."""

import os
from pathlib import Path
import shutil
import subprocess
import sys

from packoff_monitor.__main__ import EXECUTABLES
import pytest

pytestmark = [pytest.mark.colcon, pytest.mark.subprocess]
REPO = Path(__file__).resolve().parents[1]
PACKAGE_FILES = ['package.xml', 'setup.py', 'setup.cfg', 'resource', 'packoff_monitor',
                 'config', 'launch']


@pytest.fixture(scope='module')
def installed(tmp_path_factory):
    """Build a copy of the package with ``colcon build``; return the install base."""
    work = tmp_path_factory.mktemp('ws')
    src = work / 'src' / 'packoff_monitor'
    src.mkdir(parents=True)
    for name in PACKAGE_FILES:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name,
                            ignore=shutil.ignore_patterns('__pycache__'))
        elif (REPO / name).exists():
            shutil.copy2(REPO / name, src / name)
    (src / 'bags').mkdir()
    for well in REPO.glob('bags/*well*.yaml'):
        shutil.copy2(well, src / 'bags' / well.name)
    colcon = Path(sys.executable).parent / 'colcon'
    proc = subprocess.run([str(colcon), 'build', '--base-paths', 'src'], cwd=work,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return work / 'install'


def test_every_executable_lands_in_lib(installed):
    lib = installed / 'packoff_monitor' / 'lib' / 'packoff_monitor'
    for name in EXECUTABLES:
        exe = lib / name
        assert exe.is_file(), f'{exe} missing'
        assert os.access(exe, os.X_OK)
        first = exe.read_text().splitlines()[0]
        assert first.startswith('#!') and 'python' in first


def test_ament_index_finds_the_package(installed):
    env = dict(os.environ)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(
        [str(installed / 'packoff_monitor'), env.get('AMENT_PREFIX_PATH', sys.prefix)])
    code = ('from ament_index_python.packages import get_package_prefix, '
            'get_package_share_directory; '
            "print(get_package_prefix('packoff_monitor')); "
            "print(get_package_share_directory('packoff_monitor'))")
    proc = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    prefix, share = proc.stdout.split()
    assert Path(prefix) == installed / 'packoff_monitor'
    assert (Path(share) / 'package.xml').is_file()
    assert list(Path(share).glob('wells/*.yaml')), 'well files not installed'


def test_launch_files_and_operator_config_are_installed(installed):
    share = installed / 'packoff_monitor' / 'share' / 'packoff_monitor'
    for rel in ('launch/packoff_monitor.launch.py', 'launch/packoff_monitor.launch.xml',
                'config/packoff_monitor.params.yaml', 'config/packoff_monitor.analyzers.yaml',
                'config/packoff_monitor.foxglove.json', 'config/record_topics.txt',
                'config/security/packoff_monitor.policy.xml'):
        assert (share / rel).is_file(), f'{rel} not installed'
