"""Evaluation: one episode and its record (``episodes``), navigation metrics, the held-out episode tasks
and their workers (``runs``), row files (``files``), the rows' configs, checks and resume (``rows``), and snapshot
selection."""
