"""The launch files start the package's own executables with parameters the nodes know.

launch and launch_ros are not installable here: the launch description is
checked as data in every run (the Python file's module-level tables, imported
without launch; the XML file parsed), and built with launch_ros where it is
importable (skipped, saying so, elsewhere).
"""

import ast
import importlib.util
from pathlib import Path
import xml.etree.ElementTree as ET

from packoff_monitor.ros.params import DETECTOR, OBSERVER, ROS_PARAMS
import pytest

REPO = Path(__file__).resolve().parents[1]
LAUNCH_PY = REPO / 'launch' / 'packoff_monitor.launch.py'
LAUNCH_XML = REPO / 'launch' / 'packoff_monitor.launch.xml'
SPECS = {'observer': OBSERVER, 'detector': DETECTOR}
NODE_NAMES = {'observer': 'packoff_observer', 'detector': 'packoff_detector'}


def setup_executables() -> dict:
    """setup.py's EXECUTABLES table, read with ast (setup.py runs setup() when imported)."""
    tree = ast.parse((REPO / 'setup.py').read_text(encoding='utf-8'))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, 'id', '') == 'EXECUTABLES'
                                                for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError('setup.py has no EXECUTABLES')


def launch_module():
    """Import the launch file as a module (it imports launch only inside a function)."""
    spec = importlib.util.spec_from_file_location('packoff_monitor_launch', LAUNCH_PY)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def known(exe: str) -> set:
    """Parameter names node ``exe`` declares, plus those of every rclpy node."""
    return {s.name for s in SPECS[exe]} | set(ROS_PARAMS)


def test_python_launch_starts_the_two_node_executables():
    mod = launch_module()
    exes = setup_executables()
    assert [exe for exe, _ in mod.NODES] == ['observer', 'detector']
    for exe, name in mod.NODES:
        assert exe in exes and exes[exe].startswith('packoff_monitor.ros.')
        assert name == NODE_NAMES[exe]
        module = importlib.import_module(exes[exe].split(':')[0])
        assert module.NODE_NAME == name


def test_python_launch_passes_only_parameters_the_nodes_declare():
    mod = launch_module()
    assert {'params_file', 'well_file', 'calibration_file', 'baseline_file', 'namespace',
            'use_sim_time'} <= set(mod.ARGUMENTS)
    for exe, _ in mod.NODES:
        names = set(mod.PARAMETER_ARGUMENTS[exe])
        assert names <= known(exe), names - known(exe)
        assert set(mod.ARGUMENTS) >= names
    # Empty file arguments keep the params file's values; use_sim_time is a boolean.
    assert mod.node_parameters('observer', {'use_sim_time': 'true', 'well_file': ''}) == \
        {'use_sim_time': True}
    assert mod.node_parameters('detector', {'baseline_file': '/var/b.yaml'}) == \
        {'baseline_file': '/var/b.yaml', 'use_sim_time': False}


def test_xml_launch_matches_the_package():
    root = ET.parse(LAUNCH_XML).getroot()
    exes = setup_executables()
    args = {a.get('name') for a in root.iter('arg')}
    assert {'params_file', 'namespace', 'use_sim_time'} <= args
    nodes = list(root.iter('node'))
    assert [(n.get('exec'), n.get('name')) for n in nodes] == list(launch_module().NODES)
    for node in nodes:
        assert node.get('pkg') == 'packoff_monitor' and node.get('exec') in exes
        for param in node.iter('param'):
            if param.get('name') is not None:
                assert param.get('name') in known(node.get('exec'))
            else:
                assert param.get('from') == '$(var params_file)'


def test_setup_installs_the_launch_files():
    text = (REPO / 'setup.py').read_text(encoding='utf-8')
    assert "'/launch', glob('launch/*.launch.*')" in text


def test_launch_description_builds_with_launch_ros():
    pytest.importorskip('launch_ros', reason='launch_ros is not installable here (PLATFORM.md): '
                        'the launch description is checked as data above')
    from launch import LaunchContext
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch_ros.actions import Node

    desc = launch_module().generate_launch_description()
    declared = {e.name for e in desc.entities if isinstance(e, DeclareLaunchArgument)}
    assert {'params_file', 'namespace', 'use_sim_time'} <= declared
    context = LaunchContext()
    for name in declared:
        context.launch_configurations[name] = ''
    context.launch_configurations['params_file'] = str(REPO / 'config' /
                                                       'packoff_monitor.params.yaml')
    context.launch_configurations['use_sim_time'] = 'false'
    opaque = [e for e in desc.entities if isinstance(e, OpaqueFunction)]
    nodes = [n for o in opaque for n in o.execute(context) if isinstance(n, Node)]
    assert sorted(n.node_executable for n in nodes) == ['detector', 'observer']
