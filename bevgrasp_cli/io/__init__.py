"""Readers and writers that map files on disk onto :class:`bevgrasp_cli.types.Frame`."""
