"""setuptools script for the ftc_bringup package: built by colcon (the launch file, `ros2 run ftc_bringup
ftc-launch`) and installed editable into the venv by scripts/setup.sh (ftc-launch and ftc-replay in
.venv/bin, which work without the workspace sourced)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'ftc_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.launch.py'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ftc_ros developers',
    maintainer_email='ftc-ros-dev@example.com',
    description='Starting the ftc_ros graph: node processes, ROS domains, ftc-launch, ftc-replay, the launch file',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'ftc-launch = ftc_bringup.launcher:main',
            'ftc-replay = ftc_bringup.replay:main',
        ],
    },
)
