"""cffi build script for the servo-rt C core (out-of-line API mode).

The C API is declared in thin ``*_cdef.h`` headers (pymunk style): plain C
declarations that cffi can parse (no includes, no include guards, integer
``#define`` constants only). ``servo_rt.h`` includes them for the C sources.

Every ``csrc/*_cdef.h`` is read, in the order of CDEF_ORDER first and then
alphabetically, and every ``csrc/*.c`` is compiled into ``servo_rt._core``.
Adding a module to the core is adding ``foo_cdef.h`` + ``foo.c``; nothing here
changes.
"""
from __future__ import annotations

from pathlib import Path

from cffi import FFI

HERE = Path(__file__).resolve().parent
# Headers whose types others use come first.
CDEF_ORDER = ["types_cdef.h", "segment_cdef.h", "control_cdef.h", "axis_cdef.h", "rtloop_cdef.h",
              "udpmc_cdef.h", "plant_cdef.h"]


def cdef_headers() -> list[Path]:
    found = {p.name: p for p in HERE.glob("*_cdef.h")}
    ordered = [found.pop(name) for name in CDEF_ORDER if name in found]
    return ordered + [found[name] for name in sorted(found)]


def sources(absolute: bool = False) -> list[str]:
    # setuptools wants paths relative to the project root; cffi's own compile() absolute ones
    root = HERE.parent
    return [str(p if absolute else p.relative_to(root)) for p in sorted(HERE.glob("*.c"))]


def make_builder(absolute: bool = False) -> FFI:
    ffi = FFI()
    ffi.cdef("\n".join(p.read_text() for p in cdef_headers()))
    ffi.set_source(
        "servo_rt._core",
        '#include "servo_rt.h"\n',
        sources=sources(absolute),
        include_dirs=[str(HERE)],
        extra_compile_args=["-std=c11", "-O2", "-Wall", "-Wextra",
                            "-Werror=implicit-function-declaration", "-D_GNU_SOURCE",
                            "-fno-math-errno"],
        libraries=["m", "rt", "pthread"],
        py_limited_api=True,
    )
    return ffi


ffibuilder = make_builder()

if __name__ == "__main__":
    # Development build in place: python csrc/build_core.py
    import sys

    out = make_builder(absolute=True).compile(tmpdir=str(HERE.parent / "build" / "cffi"), verbose=False)
    dest = HERE.parent / "src" / "servo_rt"
    so = Path(out)
    target = dest / so.name
    # write beside and rename: processes that have the old module mapped keep their copy
    tmp = target.with_suffix(".tmp")
    tmp.write_bytes(so.read_bytes())
    tmp.chmod(0o755)
    tmp.replace(target)
    print(f"built {target}", file=sys.stderr)
