"""Design analyses: Monte Carlo workspace, manipulability and singularity, statics sweeps, figures.

workspace (sampling, coverage), batch_statics (fast J_L and tension test), ellipse, singularity,
statics_sweep (Figure 8, compliance), mounts, plots.
"""
