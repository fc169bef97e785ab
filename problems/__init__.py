"""Concrete plants (hover, HEV driving shaft, clutch actuator) and problem sets (thesis examples, random CA sets).

Plants stand on ``workbench`` and never import ``solvers``.
"""
