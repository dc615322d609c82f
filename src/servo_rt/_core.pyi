# The compiled C core (cffi API mode, built by csrc/build_core.py): ffi and lib are generated
# from csrc/*_cdef.h, so their members are not typed here.
from typing import Any

ffi: Any
lib: Any
