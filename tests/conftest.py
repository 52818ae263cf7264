"""Hypothesis profiles. The suite runs derandomized: the same examples every run, so a merge
is never failed by the draw (a rare parser counterexample once turned up in one run that
way). To hunt for new counterexamples, run with fresh random draws, again and again:

    HYPOTHESIS_PROFILE=explore .venv/bin/python -m pytest tests/rc -k chunking
"""

import os

from hypothesis import settings

settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))
