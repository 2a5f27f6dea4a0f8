"""Packaging of swarm_viz (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'swarm_viz'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/layouts', glob('layouts/*.json')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='swarmnet maintainers',
    maintainer_email='swarmnet@example.com',
    description=(
        'Live view of the sites in Foxglove: robots, leader, path and arena as a 3D scene, '
        'link statistics, controller status and matrix delays as plots, over the Foxglove '
        'WebSocket protocol (foxglove-sdk).'),
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'live_view = swarm_viz.live_view_node:main',
            'live_view_layout = swarm_viz.layout:main',
        ],
    },
)
