"""Shared pytest configuration: hypothesis settings profiles.

``ci`` (the default) keeps the property tests bounded so the default suite stays
fast on 2 shared cores; ``dev`` explores more.  Select with
``HYPOTHESIS_PROFILE=dev python -m pytest``.  ``ci`` is derandomized (a fixed
seed), so a failure there reproduces exactly.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
    print_blob=True,
)
settings.register_profile(
    "dev",
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    print_blob=True,
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
