from setuptools import find_packages, setup

package_name = 'nerfdyn_common'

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
    maintainer='nerfdyn developers',
    maintainer_email='nerfdyn@example.com',
    description='nerfdyn: what every node shares (the node runner with a clean stop, shutdown-safe publishing).',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
)
