from glob import glob

from setuptools import find_packages, setup

package_name = 'subdive_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        ('share/' + package_name + '/config/security', glob('config/security/*.xml')),
        ('share/' + package_name + '/config/dask', glob('config/dask/*.yaml')),
    ],
    scripts=['scripts/subdive_keystore'],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='subdive_ros maintainers',
    maintainer_email='subdive@example.com',
    description='Minimum-time submarine depth maneuvers: planner, controller, plant nodes.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'subdive = subdive_ros.cli:main',
            'planner = subdive_ros.nodes.planner_node:main',
            'controller = subdive_ros.nodes.controller_node:main',
            'plant = subdive_ros.nodes.plant_node:main',
            'recorder = subdive_ros.nodes.recorder_node:main',
            'world = subdive_ros.nodes.world_node:main',
            'vehicle = subdive_ros.nodes.vehicle_node:main',
        ],
    },
)
