"""Packaging of swarm_testing (ament_python)."""

from setuptools import find_packages, setup

package_name = 'swarm_testing'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='swarmnet maintainers',
    maintainer_email='swarmnet@example.com',
    description=(
        "swarmnet's test tools: ROS domains leased per test run, launch-free node-test "
        'helpers, a pytest plugin, and the userspace network impairment relay.'),
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'impair = swarm_testing.impair:main',
        ],
        'pytest11': [
            'swarm_testing = swarm_testing.pytest_plugin',
        ],
    },
)
