"""nerfdyn_planner: see setup.cfg; the node config and the task files are installed under share/."""
from glob import glob

from setuptools import setup

installed = {'': ['package.xml'], 'config': glob('config/*.yaml'), 'config/tasks': glob('config/tasks/*.yaml')}
setup(data_files=[('share/ament_index/resource_index/packages', ['resource/nerfdyn_planner'])]
      + [(f'share/nerfdyn_planner/{where}'.rstrip('/'), files) for where, files in installed.items()])
