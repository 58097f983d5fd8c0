"""setuptools script for the ftc_robot ament_python package (built by colcon)."""

from setuptools import find_packages, setup

package_name = 'ftc_robot'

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
    description='The FD/FTC loop on ros2_control topics: robot adapter and MuJoCo plant nodes',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'robot_adapter_node = ftc_robot.robot_adapter_node:main',
            'mujoco_plant_node = ftc_robot.mujoco_plant_node:main',
        ],
    },
)
