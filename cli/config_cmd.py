"""``lbl config``: check and show vehicle configurations (being written)."""

from __future__ import annotations

import click


@click.group()
def config() -> None:
    """Validate vehicle configurations and show the effective defaults."""
