"""Packaging of overhead_tracker (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'overhead_tracker'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='swarmnet maintainers',
    maintainer_email='swarmnet@example.com',
    description=(
        'Overhead-camera tracker: AprilTag detection, arena homography calibration, '
        'filtered poses and velocities of every robot, fused over several cameras.'),
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'tracker = overhead_tracker.tracker_node:main',
            'track = overhead_tracker.offline:track_main',
            'calibrate = overhead_tracker.offline:calibrate_main',
            'calibrate_intrinsics = overhead_tracker.offline:calibrate_intrinsics_main',
        ],
    },
)
