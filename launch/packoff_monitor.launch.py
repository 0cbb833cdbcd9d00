"""Launch both packoff_monitor nodes: ``ros2 launch packoff_monitor packoff_monitor.launch.py``.

Arguments (``name:=value``):

* ``params_file``: the nodes' parameter file (default: the installed
  ``share/packoff_monitor/config/packoff_monitor.params.yaml``);
* ``well_file``, ``calibration_file``, ``baseline_file``: override the
  params file's values when given (empty = keep the file's);
* ``namespace``: both nodes, their topics, services and status names move
  under it (``/well7/packoff/alarm``); default the root;
* ``use_sim_time``: ``true`` to run on ``/clock`` (a replayed bag).

What the description holds (node executables and names, the arguments, the
parameters each node gets) is plain data at module level, so that the tests
check it against the package without launch installed; launch and launch_ros
are imported only by :func:`generate_launch_description`.
"""

PACKAGE = 'packoff_monitor'

#: (executable, node name): the package's node executables (setup.py EXECUTABLES).
NODES = (
    ('observer', 'packoff_observer'),
    ('detector', 'packoff_detector'),
)

#: Launch argument -> (default, description).
ARGUMENTS = {
    'params_file': ('', 'parameter file of both nodes (default: the installed '
                        'config/packoff_monitor.params.yaml)'),
    'well_file': ('', "the well file; empty = the params file's well_file"),
    'calibration_file': ('', "calibration file from calibrate; empty = the params file's"),
    'baseline_file': ('', "detector baseline file; empty = the params file's"),
    'namespace': ('', 'namespace of both nodes (e.g. well7); empty = the root'),
    'use_sim_time': ('false', 'true: run on /clock (a bag replayed with --clock)'),
}

#: Node executable -> the launch arguments passed to it as parameters of the same name.
PARAMETER_ARGUMENTS = {
    'observer': ('well_file', 'calibration_file', 'use_sim_time'),
    'detector': ('well_file', 'calibration_file', 'baseline_file', 'use_sim_time'),
}


def node_parameters(executable: str, values: dict) -> dict:
    """Return the parameter overrides of ``executable`` from the launch argument values.

    An empty file argument keeps the params file's value; ``use_sim_time`` is a
    boolean.
    """
    out = {}
    for name in PARAMETER_ARGUMENTS[executable]:
        value = values.get(name, ARGUMENTS[name][0])
        if name == 'use_sim_time':
            out[name] = str(value).strip().lower() in ('true', '1', 'yes')
        elif value:
            out[name] = value
    return out


def generate_launch_description():
    """Return the LaunchDescription: the arguments and both nodes."""
    import os

    from ament_index_python.packages import get_package_share_directory
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    default_params = os.path.join(get_package_share_directory(PACKAGE), 'config',
                                  'packoff_monitor.params.yaml')

    def nodes(context):
        values = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
        params_file = values['params_file'] or default_params
        return [Node(package=PACKAGE, executable=exe, name=name,
                     namespace=values['namespace'] or None, output='screen',
                     emulate_tty=True,
                     parameters=[params_file, node_parameters(exe, values)])
                for exe, name in NODES]

    args = [DeclareLaunchArgument(name, default_value=default, description=text)
            for name, (default, text) in ARGUMENTS.items()]
    return LaunchDescription(args + [OpaqueFunction(function=nodes)])
