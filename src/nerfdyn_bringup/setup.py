"""nerfdyn_bringup: the launch files and their parameter files go to share/; the rest is in setup.cfg."""
from glob import glob

from setuptools import setup

marker = ('share/ament_index/resource_index/packages', ['resource/nerfdyn_bringup'])
setup(data_files=[marker, ('share/nerfdyn_bringup', ['package.xml']),
                  *((f'share/nerfdyn_bringup/{d}', glob(f'{d}/*.yaml')) for d in ('launch', 'config'))])
