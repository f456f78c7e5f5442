"""How long the fuzz campaigns run: short and reproducible in ``make test``, long in ``make fuzz``.

``WINGBEAT_FUZZ=long`` (what ``make fuzz`` sets) selects the ``wingbeat-long`` hypothesis profile: each test
runs ``LONG_FACTOR`` times its examples, randomly seeded, with the example database on (a failure found is
replayed first next time). Otherwise the ``wingbeat-ci`` profile runs each test's few examples derandomized
(the same inputs on every run, so CI is reproducible) without a database. Neither has a deadline: a loaded
2-core machine makes any example slow now and then.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

LONG = os.environ.get("WINGBEAT_FUZZ", "") == "long"
LONG_FACTOR = 50  # examples of the long campaign per example of the short one
_SLOW_IS_FINE = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example]

settings.register_profile("wingbeat-ci", deadline=None, derandomize=True, database=None, print_blob=True,
                          suppress_health_check=_SLOW_IS_FINE)
settings.register_profile("wingbeat-long", deadline=None, print_blob=True, suppress_health_check=_SLOW_IS_FINE)
PROFILE = "wingbeat-long" if LONG else "wingbeat-ci"


def campaign(examples: int) -> settings:
    """Hypothesis settings of a fuzz test that runs ``examples`` examples in the short campaign."""
    return settings(settings.get_profile(PROFILE), max_examples=examples * (LONG_FACTOR if LONG else 1))
