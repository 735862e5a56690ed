"""Test-suite settings shared by every folder.

Property-based tests draw the same examples on every run (``derandomize``), so that the suite
gives the same verdict on every machine and CI run; ``HYPOTHESIS_PROFILE=explore`` draws new
random examples (and more of them) to hunt for bugs locally.
"""

import os

from hypothesis import settings

settings.register_profile("repeatable", derandomize=True, database=None)
settings.register_profile("explore", max_examples=500, database=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))
