from glob import glob

from setuptools import find_packages, setup

package_name = 'nerfdyn_perception'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['data/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.yaml')),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.xml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='nerfdyn developers',
    maintainer_email='nerfdyn@example.com',
    description='nerfdyn: color-threshold object masks, calibration, multi-view synchronizer, mask_node.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'mask_node = nerfdyn_perception.mask_node:main',
            'hsv_tool = nerfdyn_perception.hsv_tool:main',
        ],
    },
)
