"""Errors that stop a training run with a clear message (no torch import)."""

from softtrack.errors import InputError, RunError


class TrainingGuardError(RunError):
    """A section-9 safeguard stopped the run (replay mismatch, KL, non-finite value)."""


class TrainInputError(InputError):
    """A bad `softtrack train` argument, found before anything is written."""
