"""Evaluation: one episode and its record (``episodes``), navigation metrics, the held-out episode tasks
and their workers (``runs``), row files, and snapshot selection."""
