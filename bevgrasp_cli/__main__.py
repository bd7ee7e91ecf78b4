"""``python -m bevgrasp_cli`` runs the command line."""

from bevgrasp_cli.cli.app import main

main()
