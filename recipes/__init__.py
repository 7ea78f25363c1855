"""The paper's experiments as scripts, and the experiment layer they share (:mod:`recipes.experiment`).

Each variant script (``baseline``, ``one_layer``, ``two_layer``, ``two_stage``, ``ablations``,
``evaluate``, ``pretrain_pose_encoder``) runs as ``python recipes/NAME.py`` or
``python -m recipes.NAME``; the installed commands ``ltmvo-train NAME`` and ``ltmvo-predict`` run
them too (:mod:`recipes.console`).
"""
