"""Optimisation-modelling workbench for over-actuated systems (the generic machinery).

``workbench`` is the ground floor: it never imports ``problems``, ``solvers`` or ``studies`` by
name; they register themselves through entry points (see pyproject.toml).
"""

__version__ = "0.1.0"
