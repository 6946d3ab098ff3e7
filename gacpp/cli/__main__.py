"""``python -m gacpp.cli``: the command line, as ``python -m gacpp`` (:func:`gacpp.cli.entry`)."""

from gacpp.cli import entry

entry()
