"""Build shim: setuptools reads everything else from pyproject.toml.

The C core in csrc/ is compiled by cffi (out-of-line API mode) into the
extension module ``servo_rt._core``; see csrc/build_core.py.
"""
from setuptools import setup

setup(cffi_modules=["csrc/build_core.py:ffibuilder"])
