"""The ``jrider`` command line (:func:`main`): ``jrider trot``, ``jrider stop``,
``jrider sweep``; docs/cli.md."""
from jrider.cli.app import build_parser, main

__all__ = ["build_parser", "main"]
