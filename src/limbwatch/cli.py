"""The ``limbwatch`` command (``python -m limbwatch.cli``, kept working): see :mod:`limbwatch.workflow.cli`."""

from __future__ import annotations

import sys

from limbwatch.workflow.cli import build_parser, main

__all__ = ["build_parser", "main"]

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
