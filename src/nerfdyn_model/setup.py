"""nerfdyn_model: metadata and console scripts in setup.cfg; here what goes to share/ (config, shipped models)."""
from glob import glob

from setuptools import setup

share = 'share/nerfdyn_model'
setup(data_files=[('share/ament_index/resource_index/packages', ['resource/nerfdyn_model']), (share, ['package.xml']),
                  (f'{share}/config', glob('config/*.yaml')), (f'{share}/models/default', glob('models/default/*'))])
