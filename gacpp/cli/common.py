"""What the commands of :mod:`gacpp.cli` share: their error, the progress bar, the project's
FMUs built on demand, and the options ``--set``, ``--preset``, ``--map`` and ``--out`` read from
the parsed arguments.

The helpers keep their leading underscore: they are the command line's own, not an API.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from gacpp.core.controller import PRESETS
from gacpp.errors import GacppError

__all__ = ["CliError", "_Progress", "_ensure_fmus", "_maps", "_output_folder", "_sets"]


class CliError(GacppError, ValueError):
    """A command line that cannot be carried out; one line on stderr, exit code 2."""



def _maps(args) -> dict:
    from gacpp.cosim.binding import parse_map

    return parse_map(getattr(args, "maps", ()) or ())



class _Progress:
    """A one-line progress bar on stderr, shown only on a terminal and for runs over 2 s."""

    def __init__(self, label: str, enabled: bool):
        self.label, self.enabled, self.t0 = label, enabled and sys.stderr.isatty(), None
        self.shown = False

    def __call__(self, k: int, n: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if self.t0 is None:
            self.t0 = now
        if now - self.t0 < 2.0 and k < n:
            return
        frac = k / n if n else 1.0
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {100 * frac:5.1f} %")
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\r" + " " * 60 + "\r")
            sys.stderr.flush()


def _ensure_fmus(build_dir: str | Path, args) -> dict[str, Path]:
    """The project FMUs in ``build_dir``, built first when missing or built from other sources;
    a build is announced like the progress bar: on a terminal (and with -v), not in a script's
    stderr."""
    from gacpp.cosim.roles import default_fmus
    from gacpp.fmu.catalog import is_current

    if is_current(build_dir):  # the common case, without importing the builders
        return default_fmus(build_dir)
    from gacpp.fmu.registry import ensure_built

    def announce(text: str) -> None:
        if getattr(args, "verbose", False) or (sys.stderr.isatty() and not getattr(args, "quiet", False)):
            print(f"gacpp: {text}", file=sys.stderr, flush=True)

    return ensure_built(build_dir, announce=announce)


def _sets(args) -> list[str]:
    """``--preset``'s controller parameters as ROLE.NAME=VALUE, before the user's ``--set``."""
    return [f"controller.{name}={value}" for name, value in PRESETS[args.preset].items()] + list(args.sets)


def _output_folder(out: str) -> Path:
    """``--out``, refused before a run when it cannot be a folder for the results."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise CliError(f"--out {out}: exists and is not a folder")
    return path
