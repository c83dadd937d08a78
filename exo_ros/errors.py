"""The one root of the errors exo_ros raises.

A caller at a process boundary (a CLI's ``main``, a node's transition) catches ``ExoError`` to
tell "the project refused or failed, the message says why" apart from a programming error.
Each subclass also keeps the builtin it extended before (``ValueError``, ``RuntimeError``) so
generic callers keep working.
"""

from __future__ import annotations

__all__ = ["ExoError"]


class ExoError(Exception):
    """Base of every error class defined in ``exo_ros``."""
