"""
Run infrastructure, for any algorithm class it is given: build or resume a run (:mod:`~sb3_pixgoal.training.runs`),
atomic checkpoints and their resume (:mod:`~sb3_pixgoal.training.checkpoints`), the evaluation callbacks and the
fixed evaluation sets, the run lock, the run logs and the goal curriculum.
"""
