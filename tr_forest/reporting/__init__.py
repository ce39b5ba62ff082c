"""Reporting: the results report, its figures, overlays and videos of episodes, contact figures."""
