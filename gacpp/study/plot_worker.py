"""The child process of :class:`gacpp.study.plotting.PlotProcess`: imports matplotlib at once,
then reads one run's columns from stdin and writes its plot.

The input is a JSON header line (``summary``, ``path``, ``tau_max``, ``columns``) and then each
column as a ``.npy`` array (read with ``allow_pickle=False``: plain numbers only). It prints the
path written, or one line ``error: ...`` and exits 1.

    python -m gacpp.study.plot_worker   (started by PlotProcess, not by hand)
"""

from __future__ import annotations

import io
import json
import sys

import numpy as np

from gacpp.study.plotting import plot_run


def _warm_up() -> None:
    """Draw a small plot of the same kind into memory: the first drawing of a process loads the
    fonts and fills matplotlib's caches (about 0.2 s), now done while the parent simulates."""
    t = np.linspace(0.0, 1.0, 50)
    data = {"time": t, "theta_ref": t, "theta": t, "tau": t, "d_hat": t, "stance": (t < 0.5) * 1.0}
    plot_run(data, {"mode": "-", "scenario": "-", "rms_error_deg": 0.0}, io.BytesIO())


def main() -> int:
    try:
        _warm_up()
    except Exception:  # only a head start: the real drawing reports its own errors
        pass
    stream = io.BytesIO(sys.stdin.buffer.read())  # numpy reads .npy from a real file with fromfile()
    try:
        header = stream.readline()
        if not header:
            return 0  # the parent cancelled (its run failed): nothing to draw
        meta = json.loads(header)
        data = {name: np.lib.format.read_array(stream, allow_pickle=False) for name in meta["columns"]}
        path = plot_run(data, meta["summary"], meta["path"], tau_max=meta["tau_max"])
    except Exception as exc:  # one line for the parent, which reports it
        print(f"error: {type(exc).__name__}: {exc}".splitlines()[0], flush=True)
        return 1
    print(path, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
