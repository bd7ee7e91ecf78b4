"""bevgrasp: grasp poses from RGB-D frames by bird's-eye-view negative-space analysis.

The library is a set of plain functions over numpy arrays, one module per pipeline stage;
the command line in :mod:`bevgrasp_cli.cli` only parses, reads, calls and writes.
Conventions (frames, axes, units, grid origin) are written once in ``docs/conventions.md``.
"""

__version__ = "0.1.0"
