"""Set-up script of the ins_gnss_fusion ament_python package.

Two ways to install it:

* on a ROS 2 Jazzy install, ``colcon build`` (rclpy and the message packages come from ROS);
* anywhere else, ``pip install -e '.[ros,test]'`` in a virtual environment: the ``ros`` extra
  pulls rclpy and the message packages from the ros-jazzy-* wheels on PyPI. It is an extra so
  that a system ROS install is never shadowed.
"""
from glob import glob

from setuptools import find_packages, setup

PACKAGE_NAME = 'ins_gnss_fusion'

ROS_WHEELS = [
    'ros-jazzy-rclpy[fastrtps]',
    'ros-jazzy-sensor-msgs',
    'ros-jazzy-nav-msgs',
    'ros-jazzy-geometry-msgs',
    'ros-jazzy-std-msgs',
    'ros-jazzy-diagnostic-msgs',
    'ros-jazzy-rosgraph-msgs',
]

setup(
    name=PACKAGE_NAME,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={PACKAGE_NAME + '.ros': ['*.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE_NAME]),
        ('share/' + PACKAGE_NAME, ['package.xml']),
        ('share/' + PACKAGE_NAME + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + PACKAGE_NAME + '/launch', sorted(glob('launch/*.launch.py'))),
    ],
    python_requires='>=3.10',
    install_requires=[
        'numpy',
        'scipy',
        'numba>=0.59',                 # core.kernels: the compiled per-sample path
        'pyyaml',
        'matplotlib',
        'rosbags',
        'mcap',
        'dask[distributed]>=2024.1',   # ins-gnss-fusion batch
        'optuna>=3.0',                 # ins-gnss-fusion tune
    ],
    extras_require={
        'ros': ROS_WHEELS,
        'test': ['pytest', 'pytest-xdist'],
    },
    zip_safe=False,            # the replay reads its Fast DDS profile from the package
    maintainer='ins_gnss_fusion maintainers',
    maintainer_email='maintainers@users.noreply.insgnssfusion.example',
    description='Loosely coupled SINS/GNSS EKF (Al Bitar & Gavrilov 2019) with ROS 2 Jazzy nodes',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ins-gnss-fusion = ins_gnss_fusion.cli:main',
            'fusion_node = ins_gnss_fusion.ros.fusion_node:main',
            'outage_injector = ins_gnss_fusion.ros.outage_injector:main',
            'bag_player = ins_gnss_fusion.ros.bag_player:main',
            'bag_recorder = ins_gnss_fusion.ros.bag_recorder:main',
        ],
    },
)
