"""``python -m gacpp``: the command line (:mod:`gacpp.cli`)."""

from gacpp.cli import entry

entry()
