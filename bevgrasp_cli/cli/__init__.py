"""The command line: thin commands that parse, read, call the library and write."""
