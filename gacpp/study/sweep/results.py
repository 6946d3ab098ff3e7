"""The files of a sweep folder: ``results.csv``, ``timing.csv`` and ``sweep.json``.

``results.csv`` has one row per run (the columns of :meth:`SweepSpec.columns`), ``timing.csv``
what differs from one execution to the next (:data:`TIMING_COLUMNS`); both are appended and
flushed as runs finish (:class:`Tables`).  A table rewritten whole (a torn last line dropped,
the rows sorted at the end) and ``sweep.json`` are replaced atomically (:mod:`gacpp.files`).
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

from gacpp.files import atomic_write

__all__ = ["RESULTS", "TIMING", "META", "LOCK", "TIMING_COLUMNS", "read_results", "read_rows", "write_rows",
           "write_meta", "cell", "result_cells", "timing_cells", "Tables"]

RESULTS = "results.csv"
TIMING = "timing.csv"
META = "sweep.json"
LOCK = ".sweep.lock"  # held while a sweep writes the folder
TIMING_COLUMNS = ("run_id", "index", "worker", "pid", "instance", "new_instance", "started_unix", "run_wall_s",
                  "sim_wall_s")


def cell(v) -> str:
    """A value as the tables write it: '' for None, true/false, ``repr`` of a float."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def result_cells(spec, run, row: dict) -> list[str]:
    """The ``results.csv`` row of ``run`` (a :class:`Run` of ``spec``) from its worker ``row``."""
    return [run.run_id, str(run.index), *(cell(run.inputs.get(c)) for c in spec.input_columns()),
            *(cell(row["metrics"].get(m)) for m in spec.metrics), row["error"]]


def timing_cells(run, row: dict) -> list[str]:
    """The ``timing.csv`` row of ``run`` from its worker ``row``."""
    return [cell(row.get(c)) if c not in ("run_id", "index") else cell(run.run_id if c == "run_id" else run.index)
            for c in TIMING_COLUMNS]


def read_rows(path: Path, columns: list[str]) -> list[list[str]]:
    """Rows of a table this package wrote; a torn last line (a sweep killed while writing) is
    dropped and the file rewritten without it."""
    if not path.is_file():
        return []
    with open(path, newline="", encoding="utf-8") as f:  # CSV records: a field may hold any text
        text = f.read()
    torn = bool(text) and not text.endswith("\n")
    rows = list(csv.reader(io.StringIO(text, newline="")))
    if not rows:
        return []
    if rows[0] != list(columns):
        raise ValueError(f"{path}: its columns differ from the spec's ({', '.join(columns)}); "
                         "use another --out or --overwrite")
    body = rows[1:]
    if torn and body:
        body = body[:-1]
    good = [r for r in body if len(r) == len(columns)]
    if torn or len(good) != len(body):
        write_rows(path, columns, good)
    return good


def write_rows(path: Path, columns, rows) -> None:
    """Replace the table at ``path`` (atomically, flushed to disk) by ``columns`` and ``rows``."""
    def write(f):
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        w.writerows(rows)

    atomic_write(path, write, durable=True)


def write_meta(path: Path, meta: dict) -> None:
    """Replace ``sweep.json`` atomically."""
    atomic_write(path, json.dumps(meta, indent=2, default=str) + "\n")


def read_results(out: str | Path) -> tuple[list[str], list[dict]]:
    """``(columns, rows)`` of ``DIR/results.csv`` (values as text), sorted by ``index``."""
    path = Path(out) / RESULTS
    if not path.is_file():
        raise FileNotFoundError(f"no sweep results in {out} ({RESULTS} missing)")
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ValueError(f"{path} is empty")
    cols = rows[0]
    body = [dict(zip(cols, r)) for r in rows[1:] if len(r) == len(cols)]
    body.sort(key=lambda r: int(r["index"]))
    return cols, body


class Tables:
    """``results.csv`` and ``timing.csv`` of the folder ``out``, open to append rows (the header
    first when a file is empty).  A results row is on disk when :meth:`append` returns."""

    def __init__(self, out: Path, columns: list[str]):
        self._results = open(out / RESULTS, "a", newline="", encoding="utf-8")
        try:
            self._timing = open(out / TIMING, "a", newline="", encoding="utf-8")
        except BaseException:
            self._results.close()
            raise
        self._res_w = csv.writer(self._results, lineterminator="\n")
        self._tim_w = csv.writer(self._timing, lineterminator="\n")
        if self._results.tell() == 0:
            self._res_w.writerow(columns)
        if self._timing.tell() == 0:
            self._tim_w.writerow(TIMING_COLUMNS)

    def append(self, cells: list[str], timing: list[str]) -> None:
        self._res_w.writerow(cells)
        self._results.flush()
        os.fsync(self._results.fileno())
        self._tim_w.writerow(timing)
        self._timing.flush()

    def close(self) -> None:
        self._results.close()
        self._timing.close()

    def __enter__(self) -> "Tables":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
