"""Where the FMUs' sources are, and the ``gacpp`` tree an FMU carries in its resources.

The repository's folders ``plants/``, ``drive/`` and ``fmu_src/`` are the subpackages
``gacpp.plants``, ``gacpp.drive`` and ``gacpp.fmu_src`` (pyproject ``package-dir``). They are
found here through the import system without being imported (``find_spec`` of a subpackage
imports only ``gacpp``, whose ``__init__`` is lazy), so a source checkout with an editable
install and a wheel install both work. The builders reach them as files only.

A pythonfmu FMU carries ``resources/gacpp/``: the package's ``__init__`` and ``errors``, the
subpackages its slave needs (``core``, ``plants``, ``drive``), and ``gacpp.fmu_src`` with only its
``__init__`` and the slave base; the slave script itself sits at the top of ``resources/``. The
host-side rooms (``cosim``, ``fmu``, ``study``, the command line) never enter an FMU, which
also shows that the slaves do not depend on them.
"""

from __future__ import annotations

import hashlib
import importlib.util
import shutil
from pathlib import Path
from typing import Sequence

from gacpp.errors import MissingFileError

__all__ = ["SUBPACKAGES", "package_dir", "fmu_src_file", "stage_gacpp", "sources_digest", "sources_fingerprint",
           "SLAVE_BASE"]

#: subpackages of gacpp an FMU can carry
SUBPACKAGES = ("core", "plants", "drive")

#: the part of gacpp.fmu_src every pythonfmu FMU carries: its __init__ and the slave base
SLAVE_BASE = ("__init__.py", "base")

#: gacpp's own modules every pythonfmu FMU carries
_TOP_FILES = ("__init__.py", "errors.py")

_IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.pyo", ".pytest_cache", ".mypy_cache",
                                 "*.egg-info", ".git", ".DS_Store")


def package_dir(name: str) -> Path:
    """The folder of ``gacpp`` (``name=""``) or of the subpackage ``gacpp.<name>``."""
    full = "gacpp" + (f".{name}" if name else "")
    try:
        spec = importlib.util.find_spec(full)
    except (ImportError, ValueError):
        spec = None
    if spec is None or not spec.submodule_search_locations:
        raise MissingFileError(f"the package {full} was not found (is gacpp installed, e.g. `pip install -e .`?)")
    return Path(list(spec.submodule_search_locations)[0]).resolve()


def fmu_src_file(*relative: str) -> Path:
    """A file or folder of ``fmu_src/`` (MissingFileError naming it when it is not there)."""
    path = package_dir("fmu_src").joinpath(*relative)
    if not path.exists():
        raise MissingFileError(f"fmu_src/{'/'.join(relative)} was not found (looked at {path})")
    return path


def stage_gacpp(stage: Path, subpackages: Sequence[str]) -> Path:
    """Write ``stage/gacpp``, the tree an FMU carries (see the module docstring); returns it."""
    unknown = sorted(set(subpackages) - set(SUBPACKAGES))
    if unknown:
        raise ValueError(f"subpackages {unknown} cannot be carried by an FMU; known: {SUBPACKAGES}")
    top = stage / "gacpp"
    top.mkdir(parents=True)
    root = package_dir("")
    for name in _TOP_FILES:
        shutil.copy2(root / name, top / name)
    for name in subpackages:
        shutil.copytree(package_dir(name), top / name, ignore=_IGNORE)
    base = top / "fmu_src"
    base.mkdir()
    for name in SLAVE_BASE:
        source = fmu_src_file(name)
        if source.is_dir():
            shutil.copytree(source, base / name, ignore=_IGNORE)
        else:
            shutil.copy2(source, base / name)
    return top


def _source_files():
    for name in ("", "plants", "drive", "fmu_src"):
        root = package_dir(name)
        for path in sorted(root.rglob("*")):
            if path.suffix in (".py", ".c", ".h", ".xml") and "__pycache__" not in path.parts and path.is_file():
                yield name, root, path


def sources_fingerprint() -> str:
    """A cheap stand-in for :func:`sources_digest`: SHA-256 over each source's name, size and
    modification time (no file is read). Equal fingerprints mean unchanged sources unless a file
    was rewritten with its old size and time; ``is_current`` then still trusts the digest it
    stored with the fingerprint, so a mismatch only costs the full digest."""
    h = hashlib.sha256()
    for name, root, path in _source_files():
        st = path.stat()
        h.update(f"{name}/{path.relative_to(root).as_posix()}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def sources_digest() -> str:
    """SHA-256 over every source the FMUs are made of: gacpp (its builders included), plants,
    drive and fmu_src (Python, C, headers, model description templates).

    An FMU loaded into a process that already imported ``gacpp`` runs that process's ``gacpp``
    (one interpreter, one ``sys.modules``), so FMUs must be rebuilt whenever these change.
    """
    h = hashlib.sha256()
    for name, root, path in _source_files():
        h.update(f"{name}/{path.relative_to(root).as_posix()}".encode())
        h.update(path.read_bytes())
    return h.hexdigest()
