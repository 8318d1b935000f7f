"""Logging configuration, called only from entry points (CLI, process mains).

Library modules use ``logging.getLogger(__name__)`` and never print.
"""

from __future__ import annotations

import logging
import os


def configure_logging(level: str | int | None = None, process_name: str = "grid") -> None:
    """Send log records to stderr with the process name in each line."""
    if level is None:
        level = os.environ.get("GRID_LOG_LEVEL", "INFO")
    logging.basicConfig(
        level=level,
        format=f"%(asctime)s {process_name} %(levelname)s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        force=True,
    )
