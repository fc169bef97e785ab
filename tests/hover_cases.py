"""Random hover-size allocation problems shared by the fast-path equivalence tests."""

import numpy as np


def random_hover_box(hover, rng: np.random.Generator, perturbed: bool):
    """(B, umin, umax): B_u(x) (D.1) at a random state about the hover's equilibrium (perturbed off its row
    space when ``perturbed``) and the offset box (8.37) of a random thrust voltage u0."""
    x = hover.x_equilibrium + np.r_[rng.uniform(-0.5, 0.5, 3), rng.uniform(-2.0, 2.0, 3)]
    B = hover.input_matrix(x)
    if perturbed:
        B = B * (1.0 + 0.3 * rng.normal(size=B.shape))
    u0_squared = rng.uniform(1.0, 9.0)
    return B, np.full(4, -u0_squared), np.full(4, 16.0 - u0_squared)
