"""
The ``subdive`` command: one subcommand per study or tool, and ``mission``.

Imports every layer below it; nothing imports it.
"""

from .commands import build_parser, main

__all__ = ['build_parser', 'main']
