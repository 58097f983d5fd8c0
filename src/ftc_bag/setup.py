"""setuptools script for the ftc_bag ament_python package (built by colcon)."""

from setuptools import find_packages, setup

package_name = 'ftc_bag'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        # marker that makes the package visible in the ament index
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ftc_ros developers',
    maintainer_email='ftc-ros-dev@example.com',
    description='MCAP recorder and player nodes for the ftc_ros topics (rosbag2-compatible files without the rosbag2 CLI)',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'recorder_node = ftc_bag.recorder_node:main',
            'player_node = ftc_bag.player_node:main',
            'snapshot_node = ftc_bag.snapshot_node:main',
        ],
    },
)
