"""Design analyses: Monte Carlo workspace, manipulability and singularity, statics sweeps, figures.

workspace (sampling, coverage), ellipse, singularity,
statics_sweep (Figure 8, compliance), mounts, plots.
"""
