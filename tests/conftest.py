"""Test-suite settings.

Hypothesis runs without its per-example deadline: the first call of a numba kernel
(``lbl/kernels.py``) compiles it, which takes seconds on a fresh checkout, and Hypothesis would
report that one slow example as a flaky failure. Every test stays bounded by its example count.

Progress is off (``LBL_PROGRESS=off``) in every test, and in the commands the tests start: the
tests read what the commands say, not how far they got; ``tests/cli/test_cli_shell.py`` tests
the progress lines themselves.
"""

import os

from hypothesis import settings

settings.register_profile("lbl", deadline=None)
# CI (``.ci/run`` sets LBL_CI=1) draws the same examples on every run: a red CI blocks the
# landing, so it must not depend on the draw; local runs keep exploring (and remember what
# failed in .hypothesis/).
settings.register_profile("ci", deadline=None, derandomize=True, print_blob=True)
settings.load_profile("ci" if os.environ.get("LBL_CI") else "lbl")
os.environ["LBL_PROGRESS"] = "off"
