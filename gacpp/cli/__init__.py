"""Command line: ``gacpp simulate | build | compare | check | analyze | identify | sweep | ...``.

This is the one place that both builds FMUs and runs them, and that plots: a command that runs
the project's FMUs first makes sure they are built from the current sources
(:func:`gacpp.fmu.registry.is_current`), with a line on stderr when it builds; the engines never
build. Every command exits 0 on success and non-zero with one line on stderr on error. Nothing
imports this package (``python -m gacpp`` runs :func:`entry`).

This module holds the parser (every command's options and examples), :func:`main` and
:func:`entry`; the commands are in one module per group, :mod:`gacpp.cli.run` (simulate,
compare), :mod:`gacpp.cli.fmus` (build, package, check), :mod:`gacpp.cli.analysis` (analyze,
identify) and :mod:`gacpp.cli.sweep` (sweep, sweep-report), over what they share,
:mod:`gacpp.cli.common`. A command imports its room of the project when it runs, so that
``gacpp --help`` stays fast and works without the optional extras.
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import sys

from gacpp import __version__
from gacpp.cli.analysis import _cmd_analyze, _cmd_identify
from gacpp.cli.common import CliError
from gacpp.cli.fmus import _cmd_build, _cmd_check, _cmd_package
from gacpp.cli.run import _cmd_compare, _cmd_simulate
from gacpp.cli.sweep import _cmd_sweep, _cmd_sweep_report
from gacpp.core.controller import MODES, PRESETS
from gacpp.core.paper import TABLE2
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
                        help="the FMU variable that stands for a contract variable (repeatable): "
                             "plant.theta=inertia.phi")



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
    s.add_argument("--controller-fmu", metavar="FMU",
                   help="FMU for the controller role (default BUILD/GacppController.fmu)")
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
    g.add_argument("--controller-fmu", metavar="FMU",
                   help="FMU for the controller role (default BUILD/GacppController.fmu)")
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
                        "initial value; default 0.2, 5), rate_up, rate_down (per update; 1.25, 2.5), update_rows (200),"
                        " b_margin (the nominal B over the estimate; 0.9)")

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
    w.add_argument("--limit", type=_positive_int, metavar="N",
                   help="run at most N new runs now (continue with --resume)")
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
