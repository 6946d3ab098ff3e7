"""``gacpp simulate`` and ``gacpp compare``: the walking loop, once or for every controller variant.

Each command imports the engine it runs when it runs (the command line's startup stays light).
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from gacpp.cli.common import CliError, _ensure_fmus, _maps, _output_folder, _Progress, _sets
from gacpp.cosim.roles import ROLES

__all__ = ["_cmd_simulate", "_cmd_compare", "OUTPUTS"]


def _what_to_try(args) -> str:
    """What to try when a run ends unstable: only what applies to this run."""
    tips = []
    if getattr(args, "plant", None):
        tips.append(f"check that {Path(args.plant).name} fills the plant role as intended (gacpp check --role plant: "
                    "its notes list every map, unit conversion and assumption)")
    if args.preset == "paper":
        tips.append("the recommended preset (GACPP with the DC-matched allowance filter: drop --preset paper)")
    tips.append("a lower controller.q_cutoff_hz")
    return "try " + ", or ".join(tips)


def _cmd_simulate(args) -> int:
    from gacpp.cosim.results import write_results
    from gacpp.study.plotting import PlotProcess

    out = _output_folder(args.out)
    _remove_outputs(out)
    plot = None if args.no_plot else PlotProcess()  # matplotlib loads in it while the loop runs
    try:
        return _simulate(args, out, plot, write_results)
    finally:
        if plot is not None:
            plot.cancel()


#: the files ``gacpp simulate`` writes into ``--out``
OUTPUTS = ("result.csv", "summary.json", "plot.png")


def _remove_outputs(out: Path) -> None:
    """Remove the files of an earlier run from ``out`` (:data:`OUTPUTS` only), before this run
    starts: a run that fails writes none, and one left from before would pass for its result."""
    for name in OUTPUTS:
        path = out / name
        if path.is_file() or path.is_symlink():
            path.unlink()


def _simulate(args, out: Path, plot, write_results) -> int:
    progress = _Progress("simulate", not getattr(args, "quiet", False))
    try:
        if args.engine == "inprocess":
            from gacpp.cosim.inprocess import make_setup, simulate_inprocess

            if args.plant or args.controller_fmu or args.pattern:
                raise CliError("--plant/--controller-fmu/--pattern need --engine fmu")
            result = simulate_inprocess(make_setup(args.controller, args.scenario, args.duration, _sets(args)),
                                        progress=progress)
        else:
            from gacpp.cosim.fmu_engine import run_cosimulation

            fmus = {r: p for r, p in (("controller", args.controller_fmu), ("plant", args.plant),
                                       ("pattern", args.pattern)) if p}
            if len(fmus) < len(ROLES):
                _ensure_fmus(args.build_dir, args)
            result = run_cosimulation(mode=args.controller, scenario=args.scenario, duration=args.duration,
                                      sets=_sets(args), fmus=fmus, maps=_maps(args), build_dir=args.build_dir,
                                      master=args.master, step_size=args.step_size, progress=progress)
            if not getattr(args, "quiet", False):
                for role, notes in result.config.get("notes", {}).items():
                    for note in notes:
                        print(f"note: {role} FMU: {note}", file=sys.stderr)
    finally:
        progress.close()
    summary = result.summary
    summary["preset"] = args.preset
    if "error" in summary:  # the run failed: no file that could pass for its result
        steps = len(result.data.get("time", ()))
        print(f"gacpp simulate: error: the run failed after {steps} steps: {summary['error'].splitlines()[0]}",
              file=sys.stderr)
        return 1
    if plot is not None:
        out.mkdir(parents=True, exist_ok=True)
        plot.submit(result.data, summary, out / "plot.png")  # drawn while result.csv is written
    paths = write_results(result, out)
    if plot is not None:
        paths["plot"] = plot.result()
    _print_summary(summary, paths)
    if not summary.get("stable", True):
        print(f"unstable: {summary.get('unstable_reason', 'see summary.json')}; {_what_to_try(args)}")
    return 0



def _cmd_compare(args) -> int:
    from gacpp.study.compare import format_table, run_comparison, write_comparison

    try:
        seeds = tuple(int(s) for s in args.seeds.split(",") if s.strip())
    except ValueError:
        raise CliError(f"--seeds {args.seeds!r}: expected comma-separated integers") from None
    if not seeds:
        raise CliError("--seeds: give at least one seed")
    runner = None
    if args.engine == "fmu":
        from gacpp.cosim.fmu_engine import run_cosimulation

        _ensure_fmus(args.build_dir, args)
        fmus = {r: p for r, p in (("plant", args.plant), ("pattern", args.pattern)) if p}
        maps = _maps(args)

        def fmu_runner(mode, scenario, duration, sets):
            return run_cosimulation(mode=mode, scenario=scenario, duration=duration, sets=sets, fmus=fmus, maps=maps,
                                    build_dir=args.build_dir).summary

        runner = fmu_runner
    elif args.plant or args.pattern or args.maps:
        raise CliError("--plant, --pattern and --map need --engine fmu")
    if args.scenario == "ideal":
        seeds = seeds[:1]  # nothing random in the ideal plant
    rows = run_comparison(args.scenario, seeds=seeds, duration=args.duration, extra_sets=_sets(args), runner=runner,
                          progress=lambda text: logging.getLogger("gacpp.study.compare").info("%s", text))
    paths = write_comparison(rows, args.out)
    print(format_table(rows))
    for name, path in paths.items():
        print(f"wrote {name}: {path}")
    return 0


def _print_summary(summary: dict, paths: dict) -> None:
    keys = ("mode", "scenario", "engine", "master", "rms_error_deg", "max_abs_tau_nm", "saturation_fraction",
            "chatter_index", "stable", "error", "wall_s", "realtime_factor")
    width = max(len(k) for k in keys)
    for k in keys:
        if k in summary:
            v = summary[k]
            print(f"{k:<{width}}  {v:.4f}" if isinstance(v, float) else f"{k:<{width}}  {v}")
    for name, path in paths.items():
        print(f"{'wrote ' + name:<{width}}  {path}")
