"""``gacpp sweep`` and ``gacpp sweep-report``: robustness sweeps on Dask and their report.

Each command imports the sweep when it runs: Dask is the optional [sweep] extra.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

from gacpp.cli.common import CliError, _ensure_fmus

__all__ = ["_cmd_sweep", "_cmd_sweep_report"]


def _ensure_fmu_set(spec_path: Path, args) -> None:
    """The C FMUs of a spec that names the native set (``fmus = "native"``), built into
    --build-dir when missing (``gacpp build`` makes them when a C compiler is present)."""
    from gacpp.study.sweep import parse_spec
    from gacpp.study.sweep.bind import set_paths

    spec = parse_spec(spec_path.read_text(encoding="utf-8"), source=str(spec_path), base_dir=spec_path.parent)
    missing = [p for r, p in set_paths(spec.fmu_set, args.build_dir).items() if r not in spec.fmu_paths
               and not p.is_file()] if spec.fmu_set == "native" else []
    if missing:
        from gacpp.fmu.registry import build_native_fmu

        for path in missing:
            if getattr(args, "verbose", False):
                print(f"gacpp: building {path} ...", file=sys.stderr, flush=True)
            if build_native_fmu(path.stem, args.build_dir) is None:
                raise CliError(f"{spec_path}: fmus = \"native\" needs {path.name}, which cannot be built here "
                               "(no C compiler?); use the python set")


def _cmd_sweep(args) -> int:
    from gacpp.study.sweep import RESULTS, load_spec, read_results, run_sweep

    if importlib.util.find_spec("distributed") is None:
        raise CliError("gacpp sweep needs the [sweep] extra (dask.distributed is not installed): "
                       "pip install 'gacpp[sweep]'")

    spec_path = Path(args.spec)
    if not spec_path.is_file():
        raise CliError(f"sweep spec not found: {spec_path}")
    _ensure_fmus(args.build_dir, args)
    _ensure_fmu_set(spec_path, args)
    spec = load_spec(spec_path, build_dir=args.build_dir)
    out = Path(args.out) if args.out else Path("out") / "sweep" / spec_path.stem
    quiet = bool(getattr(args, "quiet", False))
    try:
        res = run_sweep(spec, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                        overwrite=args.overwrite, limit=args.limit, verbose=bool(getattr(args, "verbose", False)),
                        dashboard=args.dashboard, progress=False if quiet else None)
    except KeyboardInterrupt:
        done = len(read_results(out)[1]) if (out / RESULTS).is_file() else 0
        print(f"sweep interrupted: {done} runs in {out / RESULTS}; continue with --resume", file=sys.stderr)
        return 130
    rate = f", {res.runs_per_s:.2f} runs/s on {res.workers} workers" if res.new else ""
    if not quiet:
        print(f"{spec.name}: {res.done} of {res.total} runs in {out / RESULTS} ({res.new} new{rate}); "
              f"{res.failed} with an error")
    if not res.complete and not quiet:
        print(f"not complete: continue with gacpp sweep {args.spec} --out {out} --resume")
    if res.failed and not args.allow_failures:
        print(f"{res.failed} runs ended with an error (column 'error' of {out / RESULTS}); "
              "--allow-failures to exit 0", file=sys.stderr)
        return 1
    return 0


def _cmd_sweep_report(args) -> int:
    from gacpp.study.sweep import write_report

    for name, path in write_report(args.dir, x=args.x, y=args.y, by=args.by).items():
        print(f"wrote {name}: {path}")
    return 0
