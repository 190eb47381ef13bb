"""``python -m tubeloc`` = the ``tubeloc`` command."""

from tubeloc.cli import entry

entry()
