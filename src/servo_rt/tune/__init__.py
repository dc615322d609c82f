"""``servo-rt tune``: measure an axis, identify its flexible-joint model, design its
feed-forward and PID (docs/tune.md).

* :mod:`~servo_rt.tune.config` the procedure's settings and budgets ([tune] table);
* :mod:`~servo_rt.tune.excite` the safety limits, the
  :class:`~servo_rt.tune.excite.MeasurementSource` protocol and its offline implementation
  on the C simulator, the excitation signals;
* :mod:`~servo_rt.tune.phases` the procedure as phases (friction test, multisine passes);
* :mod:`~servo_rt.tune.model` the motor-side two-mass model and its sampled response;
* :mod:`~servo_rt.tune.identify` FRF (H1 with the excitation as reference), the two-mass fit
  with confidence intervals, Coulomb/viscous friction;
* :mod:`~servo_rt.tune.design` PID by the documented rule, margins with the sample delay,
  the fourth-order and friction feed-forward;
* :mod:`~servo_rt.tune.report` tune.json, the PNG, the TOML block, ``--write``.
"""
from servo_rt.tune.config import TuneConfig
from servo_rt.tune.procedure import TuneResult, run_offline, run_source

__all__ = ["TuneConfig", "TuneResult", "run_offline", "run_source"]
