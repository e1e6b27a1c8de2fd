"""ament_python package definition of servo_ros (also installable with plain pip)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'servo_ros'

NODES = ['plant', 'controller', 'monitor', 'reference', 'recorder', 'bridge', 'container']

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['tests', 'tests.*', 'tools', 'tools.*']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + package_name + '/config/scenarios', sorted(glob('config/scenarios/*.yaml'))),
        ('share/' + package_name + '/config/foxglove', sorted(glob('config/foxglove/*.json'))),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.py'))),
    ],
    python_requires='>=3.11,<3.14',
    install_requires=[
        'numpy>=1.26,<3',
        'scipy>=1.11,<2',
        'control>=0.10,<0.11',
        'PyYAML>=6,<7',
        'mcap>=1.2,<2',
    ],
    extras_require={
        'ros': ['ros-jazzy-rclpy[fastrtps]>=7.1,<8', 'ros-jazzy-common-interfaces>=5.3'],
        'report': ['matplotlib>=3.8,<4'],
        'foxglove': ['foxglove-sdk>=0.30,<0.31'],
        'robust': ['dask[distributed]>=2024.1', 'threadpoolctl>=3.1'],
        'test': ['pytest>=8', 'pytest-timeout>=2.3', 'rosbags>=0.10,<0.12', 'mypy>=1.10,<2.6',
                 'ruff>=0.6,<0.18', 'mcap-ros2-support>=0.5', 'colcon-common-extensions>=0.3',
                 'foxglove-sdk>=0.30,<0.31', 'websockets>=13', 'dask[distributed]>=2024.1',
                 'threadpoolctl>=3.1'],
    },
    zip_safe=True,
    maintainer='servo_ros developers',
    maintainer_email='servo-ros@example.invalid',
    description='Simulated high-precision turntable servo loop as ROS 2 nodes',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'servo-ros = servo_ros.cli.main:main',
        ]
        + [f'{n} = servo_ros.ros.entry:{n}' for n in NODES],
    },
)
