"""Shared test fixtures."""

import os

import matplotlib
import numpy as np
import pytest
from hypothesis import settings

# The default run draws the same examples every time, so that CI judges a change, not a draw;
# HYPOTHESIS_PROFILE=explore draws fresh ones (run it when changing an algorithm).
settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261212)


@pytest.fixture(autouse=True)
def _close_figures():
    """Study summaries return their figures to the report, which closes them; tests that call
    summarize() directly close them here."""
    yield
    import matplotlib.pyplot as plt

    plt.close("all")
