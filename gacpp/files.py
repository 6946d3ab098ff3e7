"""Writing files so that no reader ever sees half of one: the project's one atomic-write helper.

A file is written under a temporary name in its own folder and renamed into place (``os.replace``
is atomic on POSIX and Windows), so a reader sees the old file or the new one, never a part; a
failure leaves the old file and no temporary behind. The temporary file is created with
``os.open(..., mode)``, so the result has the mode the process's umask gives (0644 under umask
022), as ``open(path, "w")`` would, and not the 0600 of ``tempfile.mkstemp``.

This module imports nothing of the project; every room may import it.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path
from typing import IO, Callable, Iterator, Union

__all__ = ["atomic_write", "replacing"]

Content = Union[bytes, str, Callable[[IO], None]]


@contextlib.contextmanager
def replacing(path: str | os.PathLike, *, mode: int = 0o666) -> Iterator[Path]:
    """A temporary path beside ``path``; renamed onto ``path`` when the block ends normally.

    The file exists (empty, with the umask's mode) when the block starts; write it by name
    (e.g. a zip archive, a compiled library). On an exception it is removed and ``path`` is
    left as it was. ``mode=0o777`` for files that must be executable.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.part")
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), mode))
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def atomic_write(path: str | os.PathLike, content: Content, *, binary: bool = False, mode: int = 0o666,
                 durable: bool = False) -> Path:
    """Write ``content`` to ``path`` atomically; returns the path.

    ``content`` is bytes, text (UTF-8, ``\n`` line ends), or a function that writes into the
    open file: a text file, or a binary one with ``binary=True``. ``durable=True`` also flushes
    the data to disk before the rename (for files a crash must not lose).
    """
    path = Path(path)
    binary = binary or isinstance(content, bytes)
    with replacing(path, mode=mode) as tmp:
        with open(tmp, "wb") if binary else open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            if callable(content):
                content(fh)
            else:
                fh.write(content)
            if durable:
                fh.flush()
                os.fsync(fh.fileno())
    return path
