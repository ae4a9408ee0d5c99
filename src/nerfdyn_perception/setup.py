"""nerfdyn_perception: setup.cfg holds the metadata; share/ gets package.xml and the configs (YAML, DDS XML)."""
from glob import glob

from setuptools import setup

configs = glob('config/*.yaml') + glob('config/*.xml')
setup(data_files=[('share/ament_index/resource_index/packages', ['resource/nerfdyn_perception']),
                  ('share/nerfdyn_perception', ['package.xml']), ('share/nerfdyn_perception/config', configs)])
