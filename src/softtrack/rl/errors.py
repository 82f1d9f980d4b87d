"""Errors that stop a training run with a clear message (no torch import)."""


class TrainingGuardError(RuntimeError):
    """A section-9 safeguard stopped the run (replay mismatch, KL, non-finite value)."""


class TrainInputError(ValueError):
    """A bad `softtrack train` argument, found before anything is written."""
