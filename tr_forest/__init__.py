"""tr-forest: a TorchRL stack for vision-guided robot navigation on forest trails."""

__version__ = "0.1.0"
