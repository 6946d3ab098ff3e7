"""Command line: ``gacpp simulate | build | compare | check | analyze | identify | sweep | ...``.

This is the one place that both builds FMUs and runs them, and that plots: a command that runs
the project's FMUs first makes sure they are built from the current sources
(:func:`gacpp.fmu.registry.is_current`), with a line on stderr when it builds; the engines never
build. Every command exits 0 on success and non-zero with one line on stderr on error. Nothing
imports this module (``python -m gacpp`` runs :func:`entry`).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import sys
import time
from pathlib import Path

from gacpp import __version__
from gacpp.core.controller import MODES, PRESETS, ControllerConfig
from gacpp.core.paper import TABLE2
from gacpp.cosim.params import parse_assignment
from gacpp.cosim.roles import ROLES
from gacpp.errors import GacppError
from gacpp.plants import SCENARIOS

__all__ = ["main", "build_parser", "entry"]

EXAMPLES = {
    "gacpp": """\
examples:
  gacpp simulate                               GACPP FMUs on the hardware-like plant, 10 s, into out/
  gacpp build                                  every FMU (and SSP, container) into build/
  gacpp compare --scenario ideal               every controller variant, one table and figure
  gacpp check build/*.fmu                      compliance checks beyond fmpy validate
  gacpp analyze --json                         sampling zeros, Ga zeros, |Zd/G|, loops, robustness map
  gacpp identify out/walk/result.csv           per-phase RLS estimates of J and B
  gacpp sweep examples/sweep_ci.toml           a robustness sweep on Dask
""",
    "simulate": """\
examples:
  gacpp simulate                               GACPP FMUs on the hardware-like plant, 10 s, into out/
  gacpp simulate --controller hybrid --scenario ideal --duration 20 --out out/hybrid
  gacpp simulate --preset paper                the paper's exact form (eq. 5, alpha0 = -1)
  gacpp simulate --set controller.q_cutoff_hz=60 --set plant.seed=3
  gacpp simulate --plant my_modelica_knee.fmu  another FMU in the plant role
  gacpp simulate --plant MyKnee.fmu --map plant.theta=inertia.phi --scenario ideal   its own names
  gacpp simulate --engine inprocess            the same loop without FMUs
""",
    "build": """\
examples:
  gacpp build                                  every FMU, the container and the SSP into build/
  gacpp build --out /tmp/fmus                  ... into another folder (then --build-dir /tmp/fmus)
""",
    "compare": """\
examples:
  gacpp compare --scenario ideal               every controller variant on the ideal plant
  gacpp compare --seeds 1,2,3,4 --set plant.delay=false --out out/nodelay
""",
    "package": """\
examples:
  gacpp package --out out/pkg                  the project's walking loop as container and SSP
  gacpp package --plant MyKnee.fmu --map plant.theta=inertia.phi --out out/myknee
  gacpp package --plant build/ExoKneeIdealC.fmu --format ssp --out out/ideal
""",
    "check": """\
examples:
  gacpp check build/*.fmu                      compliance checks beyond fmpy validate
  gacpp check --role plant my_plant.fmu        ... and the plant role contract
  gacpp check --role plant MyKnee.fmu --map plant.theta=inertia.phi --map plant.tau=torque.tau
  gacpp check --json build/GacppController.fmu
""",
    "analyze": """\
examples:
  gacpp analyze                                poles, margins, noise gain, zeros, |Zd/G|, robustness map per phase
  gacpp analyze --set controller.q_rel_degree=1 --set plant.resonance_hz=300
  gacpp analyze --plant nominal --set controller.Ts=0.0005 --json
  gacpp analyze --figure out/robustness.png    ... and the robustness map over nominal/true J and B as a figure
  gacpp analyze --guard factor_max=2 --guard rate_up=1.1   the adaptive guards' reach with other bounds
""",
    "identify": """\
examples:
  gacpp identify out/walk/result.csv           per-phase estimates of J and B (+- SE), the torque delay estimated
  gacpp identify out/walk/result.csv --tau-delay 1   ... with the delay given (and checked against the data)
  gacpp identify log.csv --json                a log with columns time, theta, tau, stance
""",
    "sweep": """\
examples:
  gacpp sweep examples/sweep_ci.toml --out out/sweep-ci          a LocalCluster, one worker per core
  gacpp sweep examples/sweep_montecarlo.toml --workers 2 --out out/mc
  gacpp sweep examples/sweep_montecarlo.toml --out out/mc --resume   continue a stopped sweep
  gacpp sweep SPEC --scheduler tcp://10.0.0.5:8786 --out out/big     an existing Dask cluster
""",
    "sweep-report": """\
examples:
  gacpp sweep-report out/mc                    summary table and figures into out/mc
  gacpp sweep-report out/mc --x plant.J_stance --y controller.q_cutoff_hz
""",
}


class CliError(GacppError, ValueError):
    """A command line that cannot be carried out; one line on stderr, exit code 2."""


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def _tau_delay(text: str) -> int | str:
    if text.strip().lower() == "auto":
        return "auto"
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer number of samples or 'auto', got {text!r}") from None


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


def _common() -> argparse.ArgumentParser:
    """-v/-q, accepted before and after the subcommand."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="log progress and details (the FMUs' messages too)")
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                        help="print errors only")
    return common


def _map_option(parser) -> None:
    parser.add_argument("--map", dest="maps", action="append", default=[], metavar="ROLE.CONTRACT_NAME=FMU_VARIABLE",
                        help="the FMU variable that stands for a contract variable (repeatable): plant.theta=inertia.phi")


def _maps(args) -> dict:
    from gacpp.cosim.binding import parse_map

    return parse_map(getattr(args, "maps", ()) or ())


def _command(sub, name: str, help: str, common, **kw) -> argparse.ArgumentParser:
    return sub.add_parser(name, help=help, parents=[common], epilog=EXAMPLES.get(name),
                          formatter_class=argparse.RawDescriptionHelpFormatter, **kw)


def build_parser() -> argparse.ArgumentParser:
    common = _common()
    p = argparse.ArgumentParser(
        prog="gacpp", parents=[common],
        description="GACPP knee-exoskeleton controller, knee plant and gait pattern: simulation, analysis, FMUs.",
        epilog=EXAMPLES["gacpp"], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"gacpp {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    s = _command(sub, "simulate", "run the walking closed loop; write result.csv, summary.json, plot.png", common)
    s.add_argument("--controller", default="gacpp", choices=MODES, help="controller mode (default gacpp)")
    s.add_argument("--scenario", default="walkon", choices=SCENARIOS, help="plant scenario (default walkon)")
    s.add_argument("--duration", type=_positive_float, default=10.0, help="simulated time in s (default 10)")
    s.add_argument("--out", default="out", help="output folder (default out/)")
    s.add_argument("--preset", choices=tuple(PRESETS), default="recommended",
                   help="controller preset: recommended (default: GACPP, DC-matched allowance filter, exact "
                        "preview) or paper (the paper's allowance filter, eq. 5)")
    s.add_argument("--set", dest="sets", action="append", default=[], metavar="ROLE.NAME=VALUE",
                   help="override a parameter of the pattern, controller or plant (repeatable; after --preset)")
    s.add_argument("--engine", default="fmu", choices=("fmu", "inprocess"),
                   help="fmu: co-simulation of FMUs (default); inprocess: the libraries without FMUs")
    s.add_argument("--master", default="gauss-seidel", choices=("gauss-seidel", "jacobi"),
                   help="co-simulation scheme (fmu engine; default gauss-seidel)")
    s.add_argument("--controller-fmu", metavar="FMU", help="FMU for the controller role (default BUILD/GacppController.fmu)")
    s.add_argument("--plant", metavar="FMU", help="FMU for the plant role (default BUILD/ExoKneePlant.fmu)")
    s.add_argument("--pattern", metavar="FMU", help="FMU for the pattern role (default BUILD/GaitPattern.fmu)")
    s.add_argument("--build-dir", default="build", help="where the project FMUs are (built when missing)")
    s.add_argument("--step-size", type=_positive_float, help="communication step in s (default: the controller's Ts)")
    _map_option(s)
    s.add_argument("--no-plot", action="store_true", help="do not write plot.png")

    b = _command(sub, "build", "build the FMUs and their reference results", common)
    b.add_argument("--out", "--build-dir", dest="out", default="build", help="output folder (default build/)")

    c = _command(sub, "compare", "every controller variant on the same plant: comparison.csv and a figure", common)
    c.add_argument("--scenario", default="walkon", choices=SCENARIOS)
    c.add_argument("--out", default="out/compare", help="output folder (default out/compare)")
    c.add_argument("--duration", type=_positive_float, default=10.0, help="simulated time per run in s")
    c.add_argument("--seeds", default="1,2,3", help="comma-separated seeds of the plant's random effects")
    c.add_argument("--engine", default="fmu", choices=("fmu", "inprocess"))
    c.add_argument("--build-dir", default="build", help="where the project FMUs are (built when missing)")
    c.add_argument("--preset", choices=tuple(PRESETS), default="recommended",
                   help="controller preset of every run (the variants set their own allowance form)")
    c.add_argument("--set", dest="sets", action="append", default=[], metavar="ROLE.NAME=VALUE",
                   help="applied to every run (e.g. plant.delay=false)")
    c.add_argument("--plant", metavar="FMU", help="FMU for the plant role (fmu engine; default BUILD/ExoKneePlant.fmu)")
    c.add_argument("--pattern", metavar="FMU", help="FMU for the pattern role (fmu engine)")
    _map_option(c)

    g = _command(sub, "package", "write a system of FMUs as a container FMU and an SSP (the contract applied)",
                 common)
    g.add_argument("--out", required=True, metavar="DIR", help="output folder")
    g.add_argument("--plant", metavar="FMU", help="FMU for the plant role (default BUILD/ExoKneePlant.fmu)")
    g.add_argument("--controller-fmu", metavar="FMU", help="FMU for the controller role (default BUILD/GacppController.fmu)")
    g.add_argument("--pattern", metavar="FMU", help="FMU for the pattern role (default BUILD/GaitPattern.fmu)")
    _map_option(g)
    g.add_argument("--set", dest="sets", action="append", default=[], metavar="ROLE.NAME=VALUE",
                   help="a parameter of the system (repeatable)")
    g.add_argument("--name", default="GacppWalkOn", help="file stem of the container and the SSP (default GacppWalkOn)")
    g.add_argument("--format", dest="formats", action="append", choices=("container", "ssp"),
                   help="write only this format (repeatable; default both: a format that cannot hold the system is "
                        "left out with the reason)")
    g.add_argument("--stop-time", type=_positive_float, default=4.0, help="DefaultExperiment stopTime in s (default 4)")
    g.add_argument("--build-dir", default="build", help="where the project FMUs are (built when missing)")

    k = _command(sub, "check", "FMU compliance checks beyond fmpy validate (one line per check)", common)
    k.add_argument("fmus", nargs="*", metavar="FMU")
    k.add_argument("--registry", metavar="DIR",
                   help="check every FMU of the project's registry in DIR against its role (the FMUs given too)")
    k.add_argument("--role", choices=ROLES, help="also check this role's contract (exit 1: it cannot fill the role)")
    _map_option(k)
    k.add_argument("--set", dest="sets", action="append", default=[], metavar="ROLE.NAME=VALUE",
                   help="a host option of the role (plant.substeps=2, plant.interface=me, plant.solver=rk4)")
    k.add_argument("--step-size", type=_positive_float,
                   help="the loop's communication step in s (default: the controller's Ts)")
    k.add_argument("--strict", action="store_true",
                   help="fail, not warn, on fmpy validate problems and on illegal calls answered OK")
    k.add_argument("--json", action="store_true", help="machine-readable output")

    a = _command(sub, "analyze", "loop analysis per phase: poles, margins, noise gain, sampling zeros, |Zd/G|, "
                 "robustness map", common)
    a.add_argument("--json", action="store_true", help="machine-readable output")
    a.add_argument("--plant", default="walkon", choices=("walkon", "nominal"),
                   help="linear plant model: walkon (two-mass transmission, torque lag, one sample of delay; "
                        "default) or nominal (the rigid model the controller assumes)")
    a.add_argument("--set", dest="sets", action="append", default=[], metavar="ROLE.NAME=VALUE",
                   help="override a controller parameter (controller.q_rel_degree=1) or a field of the plant model "
                        "(plant.resonance_hz=300)")
    a.add_argument("--figure", metavar="FILE.png",
                   help="write the robustness map (largest closed-loop pole modulus over nominal/true J and B "
                        "ratios, per phase, with the adaptive guards' reach) to FILE")
    a.add_argument("--robustness-vary", default="nominal", choices=("nominal", "plant"),
                   help="what the robustness map scales: the controller's nominal J, B (default) or the plant's")
    a.add_argument("--guard", dest="guards", action="append", default=[], metavar="NAME=VALUE",
                   help="a bound of the adaptive nominal for the robustness map: factor_min, factor_max (of the "
                        "initial value; default 0.2, 5), rate_up, rate_down (per update; 1.25, 2.5), update_rows (200)")

    i = _command(sub, "identify", "per-phase RLS identification of J and B from a log", common)
    i.add_argument("log", help="CSV with columns time, theta, tau (or tau_applied), stance (s, rad, N m, 1/0)")
    i.add_argument("--json", action="store_true", help="machine-readable output")
    for phase in ("stance", "swing"):
        m, l_ = TABLE2[phase]["m"], TABLE2[phase]["l"]
        i.add_argument(f"--m-{phase}", type=_positive_float, default=m,
                       help=f"{phase} gravity mass in kg (default {m})")
        i.add_argument(f"--l-{phase}", type=_positive_float, default=l_, help=f"{phase} lever arm in m (default {l_})")
    i.add_argument("--tau-column", default="tau", metavar="NAME",
                   help="the torque column (default tau: the command; tau_applied: what the plant applied)")
    i.add_argument("--tau-delay", type=_tau_delay, default="auto", metavar="N|auto",
                   help="samples by which the torque acts late: the torque over row k is the one logged at row "
                        "k - N (the walkon plant's command: 1; tau_applied: -1, which auto does not search); default "
                        "auto: the delay from 0 to --max-tau-delay that the data fit best, with a line saying how "
                        "sure. A given N is checked against the data")
    i.add_argument("--max-tau-delay", type=int, default=5, metavar="N",
                   help="largest delay compared, in samples (default 5)")
    i.add_argument("--encoder-quantum", type=_positive_float, metavar="RAD",
                   help="the angle's quantum, when the log's own steps do not show it")

    w = _command(sub, "sweep", "robustness sweep of many co-simulations on Dask: results.csv", common,
                 description="Run the runs of a sweep SPEC (TOML) on a Dask cluster; one row per run in "
                             "OUT/results.csv, written as runs finish.")
    w.add_argument("spec", metavar="SPEC", help="sweep spec (TOML); see examples/*.toml")
    where = w.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_positive_int, metavar="N",
                       help="worker processes of a LocalCluster (default: one per core)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="use the Dask cluster at ADDRESS (tcp://host:8786)")
    w.add_argument("--out", metavar="DIR", help="output folder (default out/sweep/<spec name>)")
    w.add_argument("--resume", action="store_true", help="continue the sweep in DIR, skipping finished runs")
    w.add_argument("--overwrite", action="store_true", help="discard the sweep in DIR and start again")
    w.add_argument("--limit", type=_positive_int, metavar="N", help="run at most N new runs now (continue with --resume)")
    w.add_argument("--build-dir", default="build", help="where the project FMUs are (built when missing)")
    w.add_argument("--dashboard", action="store_true",
                   help="serve Dask's dashboard on a loopback port and print its address (LocalCluster)")
    w.add_argument("--allow-failures", action="store_true",
                   help="exit 0 even when some runs ended with an error (default: exit 1)")

    r = _command(sub, "sweep-report", "summary table and figures of a sweep, written into its folder", common)
    r.add_argument("dir", metavar="DIR", help="folder of a sweep (results.csv, sweep.json)")
    r.add_argument("--x", metavar="COLUMN", help="x axis of the stability map (default: spec [report] or first varied)")
    r.add_argument("--y", metavar="COLUMN", help="y axis of the stability map")
    r.add_argument("--by", metavar="COLUMN", help="group column (default controller.mode when present)")

    missing = [m for m in ("can", "canopen") if importlib.util.find_spec(m) is None]
    if missing:  # the drive needs the [drive] extra (python-can, canopen)
        e = _command(sub, "drive-emulator", "the emulated CiA 402 knee drive (needs the [drive] extra)", common)
        e.set_defaults(missing=f"{', '.join(missing)} not installed")
        _EXTRA["drive-emulator"] = _needs_extra("drive")
    else:
        from gacpp.drive.cli import add_drive_commands  # light: the drive loads when the command runs

        _EXTRA.update(add_drive_commands(sub, parents=[common]))
    return p


def _needs_extra(extra: str):
    def handler(args) -> int:
        raise CliError(f"gacpp {args.command} needs the [{extra}] extra ({args.missing}): pip install 'gacpp[{extra}]'")

    return handler


_EXTRA: dict = {}  # subcommands defined by other modules: name -> handler(args) -> int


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
    plot = None if args.no_plot else PlotProcess()  # matplotlib loads in it while the loop runs
    try:
        return _simulate(args, out, plot, write_results)
    finally:
        if plot is not None:
            plot.cancel()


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


def _cmd_build(args) -> int:
    from gacpp.fmu.registry import build_all

    paths = build_all(args.out)
    for name, path in paths.items():
        print(f"{name:<16} {path}")
    return 0


def _cmd_package(args) -> int:
    from gacpp.cosim.fmu_engine import resolve_parameters
    from gacpp.cosim.roles import default_fmus
    from gacpp.fmu.packaging import package_system

    given = {r: Path(p) for r, p in (("controller", args.controller_fmu), ("plant", args.plant),
                                      ("pattern", args.pattern)) if p}
    if len(given) < len(ROLES):
        _ensure_fmus(args.build_dir, args)
    fmus = {**default_fmus(args.build_dir), **given}
    parameters = resolve_parameters(fmus, args.sets)
    out = _output_folder(args.out)
    written = package_system(fmus, out, maps=_maps(args), parameters=parameters, name=args.name,
                             formats=tuple(args.formats or ("container", "ssp")), stop_time=args.stop_time)
    for fmt, what in written.items():
        if isinstance(what, Path):
            print(f"wrote {fmt}: {what}")
        else:
            print(f"gacpp package: {fmt} not written: {what.splitlines()[0]}", file=sys.stderr)
    return 0 if any(isinstance(w, Path) for w in written.values()) else 1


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


def _cmd_check(args) -> int:
    from gacpp.cosim.check import check_fmu, format_report, to_json, verdict

    maps = _maps(args)
    options: dict = {}
    for text in args.sets:
        role, name, value = parse_assignment(text)
        if role != args.role:
            raise CliError(f"--set {text!r}: check takes the host options of --role {args.role or '(none given)'}")
        options[name] = value
    jobs = [(path, args.role) for path in args.fmus]
    if args.registry:
        from gacpp.fmu.registry import role_fmus

        registered = [(str(path), role) for role, path in role_fmus(args.registry)]
        if not registered:
            raise CliError(f"--registry {args.registry}: no FMU of the registry there (run gacpp build --out DIR)")
        jobs += registered
    if not jobs:
        raise CliError("give an FMU, or --registry DIR")
    checks = []
    for path, role in jobs:
        checks += check_fmu(path, role, mapping=maps.get(role) if role else None,
                            step_size=args.step_size, options=options if role == args.role else {}, strict=args.strict)
    print(to_json(checks) if args.json else format_report(checks))
    ok, warned, failed = verdict(checks)
    if not args.json:
        tail = f"; {jobs[0][0] if len(jobs) == 1 else 'an FMU'} cannot fill its role" \
            if failed and any(r for _, r in jobs) else ""
        warnings = f", {warned} with warnings" if warned else ""
        print(f"{ok} checks ok{warnings}, {failed} failed{tail}")
    return 1 if failed else 0


def _guard_values(texts: list[str]) -> dict:
    """``--guard NAME=VALUE`` as ``{name: number}`` (the names are checked by robustness_map)."""
    out: dict = {}
    for text in texts:
        name, sep, value = text.partition("=")
        name = name.strip()
        try:
            out[name] = int(value) if name == "update_rows" else float(value)
        except ValueError:
            sep = ""
        if not sep or not name:
            raise CliError(f"--guard {text!r}: expected NAME=NUMBER, e.g. factor_max=3")
    return out


def _cmd_analyze(args) -> int:
    from gacpp.core.analysis import plant_model
    from gacpp.core.robustness import analyze_report, robustness_map
    from gacpp.cosim.inprocess import apply_assignments

    sets: dict[str, dict] = {"controller": {}, "plant": {}}
    for text in args.sets:
        role, name, value = parse_assignment(text)
        if role not in sets:
            raise CliError(f"--set {text!r}: analyze takes controller.NAME or plant.NAME")
        sets[role][name] = value
    cfg = apply_assignments(ControllerConfig(), "controller", sets["controller"])
    cfg.validate()
    plant = apply_assignments(plant_model(args.plant), "plant", sets["plant"])
    plant.validate()
    figure = Path(args.figure) if args.figure else None
    if figure is not None and (figure.is_dir() or not figure.parent.is_dir()):
        raise CliError(f"--figure {args.figure}: not a file in an existing folder")
    robustness = robustness_map(cfg, plant, vary=args.robustness_vary, guards=_guard_values(args.guards))
    print(analyze_report(cfg, plant, as_json=args.json, robustness=robustness))
    if figure is not None:
        from gacpp.study.figures import fig_robustness

        fig_robustness(figure, robustness)
        if not args.json:
            print(f"wrote robustness map: {figure}")
    return 0


def _cmd_identify(args) -> int:
    from gacpp.core.identify import format_table, identify_log, result_to_dict

    path = Path(args.log)
    if not path.is_file():
        raise CliError(f"log file not found: {path}")
    result = identify_log(path, m_stance=args.m_stance, l_stance=args.l_stance, m_swing=args.m_swing,
                          l_swing=args.l_swing, tau_column=args.tau_column, tau_delay=args.tau_delay,
                          max_tau_delay=args.max_tau_delay, check_delay=True, encoder_quantum=args.encoder_quantum)
    print(json.dumps(result_to_dict(result), indent=2) if args.json else format_table(result))
    return 0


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


COMMANDS = {"simulate": _cmd_simulate, "build": _cmd_build, "compare": _cmd_compare, "check": _cmd_check,
            "package": _cmd_package,
            "analyze": _cmd_analyze, "identify": _cmd_identify, "sweep": _cmd_sweep,
            "sweep-report": _cmd_sweep_report}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    verbose, quiet = getattr(args, "verbose", False), getattr(args, "quiet", False)
    logging.basicConfig(level=logging.INFO if verbose else (logging.ERROR if quiet else logging.WARNING),
                        format="%(levelname)s %(name)s: %(message)s")
    if not verbose:  # FMU messages reach the user in the one error line; -v shows them all
        logging.getLogger("gacpp.fmu_src").setLevel(logging.CRITICAL)
    if not args.command:
        parser.print_help()
        return 2
    handler = COMMANDS.get(args.command) or _EXTRA[args.command]
    try:
        return handler(args)
    except (GacppError, ValueError, FileNotFoundError, OSError) as exc:
        print(f"gacpp {args.command}: error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gacpp {args.command}: interrupted", file=sys.stderr)
        return 130


def entry() -> None:
    """Console-script entry (``gacpp``, ``python -m gacpp``)."""
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    entry()
