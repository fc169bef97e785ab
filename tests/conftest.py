"""Shared test fixtures."""

import os

import matplotlib
import numpy as np
import pytest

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
