"""Reporting: the results report, its figures, overlays and videos of episodes, contact figures, and the
evaluations during a training run (``training_eval``)."""
