"""ament_python setup for tcsc_wac (also installable with plain pip)."""
import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'tcsc_wac'
HERE = os.path.dirname(os.path.abspath(__file__))


def read_requirements(name: str) -> list[str]:
    """The pinned requirement lines of a pip requirements file (options such as ``-r`` skipped)."""
    reqs: list[str] = []
    with open(os.path.join(HERE, name), encoding='utf-8') as fh:
        for raw in fh:
            line = raw.split('#', 1)[0].strip()
            if line and not line.startswith('-'):
                reqs.append(line)
    return reqs


RUNTIME = read_requirements('requirements.txt')
EXTRAS = {'test': read_requirements('requirements-test.txt')}
if os.environ.get('AMENT_PREFIX_PATH') and not os.environ.get('TCSC_WAC_PIP_DEPS'):
    # Inside a sourced ROS 2 installation rosdep provides rclpy & co (package.xml);
    # only the pip-only dependency is declared.
    RUNTIME = [r for r in RUNTIME if r.startswith('rosbags')]

# (package-relative source glob, install dir under share/tcsc_wac)
DATA_DIRS = [
    ('tcsc_sim/cases/*.yaml', 'cases'),
    ('tcsc_sim/cases/psse/*.raw', 'cases/psse'),
    ('tcsc_sim/cases/psse/*.dyr', 'cases/psse'),
    ('tcsc_control/params/*.yaml', 'params'),
]

data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
    ('share/' + PACKAGE, ['package.xml']),
]
for pattern, dest in DATA_DIRS:
    files = sorted(glob(pattern))
    if files:
        data_files.append((os.path.join('share', PACKAGE, dest), files))

CONSOLE_SCRIPTS = [
    'tcsc_study = tcsc_control.study.cli:main',
    'tcsc_simulator = tcsc_sim.nodes.simulator_node:main',
    'tcsc_coordinated_controller = tcsc_control.nodes.coordinated_node:main',
    'tcsc_scenario = tcsc_control.scenario_runner:main',
    'tcsc_stc_controller = tcsc_control.nodes.stc_node:main',
    'tcsc_recorder = tcsc_control.bag.recorder_node:main',
    'tcsc_analyze = tcsc_control.bag.analyze:main',
    'tcsc_channel = tcsc_control.channel.channel_node:main',
    'tcsc_keystore = tcsc_ros.keystore:main',
    'tcsc_state_estimator = tcsc_control.nodes.estimator_node:main',
    'tcsc_pmu_server = tcsc_control.nodes.pmu_server_node:main',
    'tcsc_pdc_client = tcsc_control.nodes.pdc_client_node:main',
]

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={
        'tcsc_sim': ['cases/*.yaml', 'cases/psse/*.raw', 'cases/psse/*.dyr'],
        'tcsc_control': ['params/*.yaml'],
        'msg_defs': ['README.md'],
    },
    data_files=data_files,
    install_requires=RUNTIME,
    extras_require=EXTRAS,
    python_requires='>=3.11',
    zip_safe=False,
    maintainer='tcsc_wac maintainers',
    maintainer_email='tcsc-wac@example.org',
    description='Wide-area stabilizing control of power grids with a TCSC over ROS 2',
    license='Apache-2.0',
    entry_points={'console_scripts': CONSOLE_SCRIPTS},
)
