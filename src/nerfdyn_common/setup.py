"""nerfdyn_common: everything is in setup.cfg but the ament index marker and package.xml."""
from setuptools import setup

setup(data_files=[('share/ament_index/resource_index/packages', ['resource/nerfdyn_common']),
                  ('share/nerfdyn_common', ['package.xml'])])
