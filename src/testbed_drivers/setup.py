"""Packaging of testbed_drivers (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'testbed_drivers'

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
        'Robot drivers for the testbeds: UCLA micro-cars over a serial radio, Khepera III'
        ' through Player, and fake robots and fleets.'),
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'driver = testbed_drivers.driver_node:main',
            'fleet_sim = testbed_drivers.fleet_sim_node:main',
            'fake_microcar = testbed_drivers.fake_microcar:main',
            'fake_player = testbed_drivers.fake_player:main',
        ],
    },
)
