"""nerfdyn_sim (metadata and console scripts: setup.cfg)."""
from setuptools import setup

PACKAGE = 'nerfdyn_sim'
setup(data_files=[('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
                  (f'share/{PACKAGE}', ['package.xml'])])
