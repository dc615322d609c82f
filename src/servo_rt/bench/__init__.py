"""Benchmarks of this machine and of the daemon (``servo-rt bench``), and their hooks.

Nothing in the production path imports this package: ``loop_jitter`` (``servo-rt bench
loop``: the servo thread beside the bare C loop and cyclictest) and ``daemon_jitter``
(``servo-rt bench daemon``: the real daemon and the simulated drive while a client streams,
with and without a GIL hog) drive the daemon from outside, as a user would.
"""
