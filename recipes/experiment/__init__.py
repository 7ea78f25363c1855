"""What the recipes are assembled from: their command line, their data, and their pipeline steps.

The recipes under ``recipes/`` read top to bottom as the experiment; the glue they share (parsing
the common options, building sources from ``--data``/``--root``, running a training stage, writing
trajectories, metrics and plots) lives here, above both ``ltmvo`` and ``envs``.
"""
