"""setuptools script for the ftc_common ament_python package (built by colcon)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'ftc_common'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    # the hand-over's Fast DDS profile (ftc_common.handover.PROFILE)
    package_data={package_name: ['handover_profile.xml']},
    data_files=[
        # marker that makes the package visible in the ament index
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # the repository's parameter presets (config is a symlink to the repo's config/;
        # colcon builds from this package dir)
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ftc_ros developers',
    maintainer_email='ftc-ros-dev@example.com',
    description='Shared rclpy code of the ftc_ros nodes, and the container that hosts several in one process',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            # several nodes of the graph in one process (see ftc_common/container.py)
            'container = ftc_common.container:main',
        ],
    },
)
