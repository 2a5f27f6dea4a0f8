"""Packaging of swarm_experiments (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'swarm_experiments'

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
        "The paper's experiments on one machine: site bring-up, the experiment runner, a "
        'rosbag2 MCAP recorder node and the analysis of a run.'),
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'recorder = swarm_experiments.recorder_node:main',
            'analyze = swarm_experiments.analyze:main',
            'reindex = swarm_experiments.reindex:main',
            'experiment = swarm_experiments.experiment:main',
            'site = swarm_experiments.bringup:main',
        ],
    },
)
