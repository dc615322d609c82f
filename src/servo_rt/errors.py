"""Exceptions shared by the whole package.

Every error a user can cause by bad input is an :class:`InputError`: its
message names what is wrong and where (file, row, column, key, parameter).
Command-line entry points turn it into one line on stderr and exit status 2.
"""
from __future__ import annotations


class ServoRtError(Exception):
    """Base class of servo-rt's own exceptions."""


class InputError(ServoRtError, ValueError):
    """Bad input from a user: a file, a CLI argument, a config key, a request."""


class CoreError(ServoRtError, RuntimeError):
    """The C core returned an error code."""

    def __init__(self, func: str, code: int) -> None:
        self.func = func
        self.code = code
        super().__init__(f"{func} failed: {core_code_name(code)} ({code})")


_CODE_NAMES = {
    0: "SRT_OK",
    1: "SRT_HOLD",
    2: "SRT_STARVED",
    3: "SRT_WAITING",
    -1: "SRT_E_ARG (bad argument)",
    -2: "SRT_E_FULL (segment queue full)",
    -3: "SRT_E_ORDER (segment does not continue the previous one)",
    -4: "SRT_E_DEGREE (degree out of range)",
    -5: "SRT_E_STATE (wrong state)",
    -6: "SRT_E_SYS (system call failed)",
}


def core_code_name(code: int) -> str:
    return _CODE_NAMES.get(code, f"unknown code {code}")
