"""Packaging of swarm_control (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'swarm_control'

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
        'The swarm model of the paper (Morse potential, velocity alignment, leader '
        'attraction), leader paths, the per-site controller node and an offline '
        'simulator.'),
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'controller = swarm_control.controller_node:main',
            'leader = swarm_control.leader_node:main',
            'safety_filter = swarm_control.safety_filter_node:main',
            'simulate = swarm_control.simulate:main',
        ],
    },
)
