"""The two kinds of refusal the command line turns into one line and exit status 2.

``InputError``: the user's input is wrong (a value, a file, a name); nothing was written.
``RunError``: a run stopped on a guard (non-finite state, a changed material world, a failed
guard of PPO, a failed study step); its run directory says so in receipt.json.
Every error class of the package that reaches the user derives from one of them.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input: the message names the problem and the fix."""


class RunError(RuntimeError):
    """A run stopped on one of its guards: the message names where."""
