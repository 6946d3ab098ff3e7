"""The project's pythonfmu FMUs as data, and whether a build folder holds them built from the
current sources: what every command checks before a run, without importing the builders
(:mod:`gacpp.fmu.registry` builds them).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

from gacpp.fmu.sources import sources_digest, sources_fingerprint

__all__ = ["PythonFmu", "PYTHON_FMUS", "PACKAGED_PARAMETERS", "STAMP", "is_current", "installed"]


@functools.lru_cache(maxsize=None)
def installed(distribution: str) -> bool:
    """Whether the distribution is installed here."""
    try:
        metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return False
    return True


@dataclass(frozen=True)
class PythonFmu:
    """One pythonfmu FMU of the project."""

    model: str                      # model name and file stem
    role: str                       # the role it fills
    script: str                     # its slave script in fmu_src/
    packages: tuple[str, ...]       # gacpp subpackages it carries (gacpp.fmu.sources)
    requirements: tuple[str, ...]   # what else its slave imports (resources/requirements.txt)
    notes: tuple[str, ...] = ()     # more lines of its documentation
    extra: str | None = None        # the optional dependencies (pip extra) its build needs

    def missing(self) -> list[str]:
        """Its requirements that are not installed here (then it is not built)."""
        return [name for name in self.requirements if not installed(name)]


PYTHON_FMUS = (
    PythonFmu("GacppController", "controller", "gacpp_controller_fmu.py", ("core",), ("numpy", "scipy")),
    PythonFmu("ExoKneePlant", "plant", "gacpp_plant_fmu.py", ("core", "plants"), ("numpy",)),
    PythonFmu("GaitPattern", "pattern", "gacpp_pattern_fmu.py", ("core", "plants"), ("numpy",)),
    PythonFmu("CanopenDrive", "plant", "gacpp_drive_fmu.py", ("core", "plants", "drive"),
              ("numpy", "canopen", "python-can"),
              ("Connecting a real drive, scaling, watchdog settings and real-time limits: `drive/README.md` "
               "of the gacpp project.",), extra="drive"),
)

#: Parameters of the packaged loops (container, SSP): see the module docstring.
PACKAGED_PARAMETERS = {"plant": {"delay": 0}}

#: File in the build folder with the digest of the sources the FMUs were built from.
STAMP = ".gacpp-sources.sha256"


def is_current(out_dir: str | Path) -> bool:
    """True when every pythonfmu FMU is in ``out_dir`` and was built from the current sources.

    The stamp holds the sources' digest and their fingerprint (names, sizes, times): when the
    fingerprint still matches, no source is read; otherwise the digest decides."""
    out = Path(out_dir)
    stamp = out / STAMP
    if not (all((out / f"{f.model}.fmu").is_file() for f in PYTHON_FMUS if not f.missing()) and stamp.is_file()):
        return False
    lines = stamp.read_text().split()
    if len(lines) >= 2 and lines[1] == sources_fingerprint():
        return True
    return bool(lines) and lines[0] == sources_digest()
