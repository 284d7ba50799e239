"""Test-suite settings.

Hypothesis runs without its per-example deadline: the first call of a numba kernel
(``lbl/kernels.py``) compiles it, which takes seconds on a fresh checkout, and Hypothesis would
report that one slow example as a flaky failure. Every test stays bounded by its example count.
"""

from hypothesis import settings

settings.register_profile("lbl", deadline=None)
settings.load_profile("lbl")
