"""Packaging of swarm_bridge (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'swarm_bridge'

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
        'The site-to-site bridge: state matrices over TLS/TCP or Zenoh with per-message '
        'delay, loss and clock-offset accounting.'),
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'bridge = swarm_bridge.bridge_node:main',
            'make_certs = swarm_bridge.certs:main',
            'router = swarm_bridge.zenoh_link.router:main',
            'state_source = swarm_bridge.state_source:main',
        ],
    },
)
