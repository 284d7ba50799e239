"""lbl — landmark-based mapping and localisation of self-driving cars.

The pure core: arrays and records in, arrays and records out. Nothing here reads or writes files,
touches the terminal, or imports click or matplotlib; that is the job of ``formats``, ``reports``
and ``cli``.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
