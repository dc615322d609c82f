"""``servo-rt demo``: the paper's Fig. 9 move over a virtual CAN bus, beside the offline simulator.

* :mod:`servo_rt.demo.moves` - the two moves (trapezoid + PID, septic + FF + PID) as control
  requests and as segment tables for the offline simulator.
* :mod:`servo_rt.demo.bus` - which virtual bus this machine offers (vcan0, a private network
  namespace for udp_multicast, or nothing, with the reason).
* :mod:`servo_rt.demo.session` - starts ``servo-rt plant`` and ``servo-rt run``, runs the moves
  through the control socket, stops both.
* :mod:`servo_rt.demo.analysis` - the residual-vibration metrics from the drive's true state,
  aligned with the daemon's recording by SYNC count.
* :mod:`servo_rt.demo.offline` - the same session in the offline closed-loop simulator.
* :mod:`servo_rt.demo.report` - the table, the JSON report, the plots.
* :mod:`servo_rt.demo.stage` - the bus part as a process (re-executed inside ``unshare --net``).
"""
