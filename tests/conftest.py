"""Shared test configuration."""
from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

# CI machines are slow, noisy 2-core VMs: no deadlines, a fixed profile.
settings.register_profile("ci", deadline=None, max_examples=60,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", deadline=None, max_examples=40)
settings.load_profile("ci" if os.environ.get("CI") else "dev")
