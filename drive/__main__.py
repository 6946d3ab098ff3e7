"""``python -m gacpp.drive drive-emulator ...`` (the same command as ``gacpp drive-emulator``)."""

import sys

from .cli import main

sys.exit(main())
