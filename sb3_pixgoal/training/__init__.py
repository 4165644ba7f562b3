"""
Run infrastructure, for any algorithm class it is given: the run in a folder (:class:`~sb3_pixgoal.training.run.Run`:
its lock, settings, build or resume, logs, final outputs and the clean-up of a failed start), atomic checkpoints
(:mod:`~sb3_pixgoal.training.checkpoints`), the evaluation callbacks and the fixed evaluation sets, and the goal
curriculum.
"""
