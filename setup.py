"""Build script of the packoff_monitor ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'packoff_monitor'

#: ``ros2 run packoff_monitor NAME`` -> module:function (docs/interface.md, "Executables").
EXECUTABLES = {
    'observer': 'packoff_monitor.ros.observer_node:main',
    'detector': 'packoff_monitor.ros.detector_node:main',
    'play': 'packoff_monitor.cli.play:main',
    'review': 'packoff_monitor.cli.review:main',
    'calibrate': 'packoff_monitor.cli.calibrate:main',
    'simulate': 'packoff_monitor.cli.simulate:main',
}

setup(
    name=PACKAGE,
    version='0.1.0',
    # packoff_testbed (evaluation and node harness) is test support, not product.
    packages=find_packages(exclude=['test', 'test.*', 'bench', 'packoff_testbed',
                                    'packoff_testbed.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml') + glob('config/*.json')
         + glob('config/*.txt')),
        ('share/' + PACKAGE + '/config/security', glob('config/security/*.xml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.*')),
        ('share/' + PACKAGE + '/wells', glob('bags/*well*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='packoff_monitor maintainers',
    maintainer_email='packoff-monitor@example.com',
    description='Online pack-off diagnosis for drilling rigs (ROS 2 Jazzy).',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [f'{name} = {target}' for name, target in EXECUTABLES.items()],
    },
)
