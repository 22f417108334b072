"""System 2 (paper 4.2): the Planning Subsystem, whose decisions Soar makes (see planning.py)."""
