"""The error a training run stops with, shared by the loop and the checks it runs."""

from __future__ import annotations


class TrainingError(RuntimeError):
    """The run cannot start or go on; the message says why and what to do."""
