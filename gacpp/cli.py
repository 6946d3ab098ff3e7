"""Command line: ``gacpp simulate | compare | analyze | identify | build | check``."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from . import __version__

__all__ = ["main", "build_parser"]

EXAMPLES = """\
examples:
  gacpp build                                  the FMUs (and SSP, container) into build/
  gacpp simulate                               GACPP FMUs on the hardware-like plant, 10 s, into out/
  gacpp simulate --controller hybrid --scenario ideal --duration 20 --out out/hybrid
  gacpp simulate --set controller.allowance=dc --set plant.seed=3
  gacpp simulate --plant my_modelica_knee.fmu  another FMU in the plant role
  gacpp simulate --engine inprocess            the same loop without FMUs
  gacpp compare --scenario ideal               every controller variant, one table and figure
  gacpp check build/*.fmu                      compliance checks beyond fmpy validate
  gacpp check --role plant my_plant.fmu        ... and the plant role contract
  gacpp analyze --json                         sampling zeros, Ga zeros and |Zd/G| per phase
  gacpp identify log.csv --json                per-phase RLS estimates of J and B
"""


_EXTRA: dict = {}  # subcommands defined by other modules: name -> handler(args) -> int


class CliError(Exception):
    """An error reported as one line on stderr with exit code 2."""


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    from .controller import MODES
    from plants import SCENARIOS

    p = argparse.ArgumentParser(
        prog="gacpp",
        description="GACPP knee-exoskeleton controller, knee plant and gait pattern: simulation, analysis, FMUs.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"gacpp {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress and details")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    s = sub.add_parser("simulate", help="run the walking closed loop; write result.csv, summary.json, plot.png",
                       epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("--controller", default="gacpp", choices=MODES, help="controller mode (default gacpp)")
    s.add_argument("--scenario", default="walkon", choices=SCENARIOS, help="plant scenario (default walkon)")
    s.add_argument("--duration", type=_positive_float, default=10.0, help="simulated time in s (default 10)")
    s.add_argument("--out", default="out", help="output folder (default out/)")
    s.add_argument("--set", dest="sets", action="append", default=[], metavar="ROLE.NAME=VALUE",
                   help="override a parameter of the pattern, controller or plant (repeatable)")
    s.add_argument("--engine", default="fmu", choices=("fmu", "inprocess"),
                   help="fmu: co-simulation of FMUs (default); inprocess: the libraries without FMUs")
    s.add_argument("--master", default="gauss-seidel", choices=("gauss-seidel", "jacobi"),
                   help="co-simulation scheme (fmu engine; default gauss-seidel)")
    s.add_argument("--controller-fmu", metavar="FMU", help="FMU for the controller role (default build/GacppController.fmu)")
    s.add_argument("--plant", metavar="FMU", help="FMU for the plant role (default build/ExoKneePlant.fmu)")
    s.add_argument("--pattern", metavar="FMU", help="FMU for the pattern role (default build/GaitPattern.fmu)")
    s.add_argument("--build-dir", default="build", help="where the project FMUs are (built when missing)")
    s.add_argument("--step-size", type=_positive_float, help="communication step in s (default: the controller's stepSize)")
    s.add_argument("--no-plot", action="store_true", help="do not write plot.png")

    b = sub.add_parser("build", help="build the FMUs and their reference results")
    b.add_argument("--out", default="build", help="output folder (default build/)")

    c = sub.add_parser("compare", help="every controller variant on the same plant: comparison.csv and a figure")
    c.add_argument("--scenario", default="walkon", choices=SCENARIOS)
    c.add_argument("--out", default="out/compare", help="output folder (default out/compare)")
    c.add_argument("--duration", type=_positive_float, default=10.0, help="simulated time per run in s")
    c.add_argument("--seeds", default="1,2,3", help="comma-separated seeds of the plant's random effects")
    c.add_argument("--engine", default="fmu", choices=("fmu", "inprocess"))
    c.add_argument("--build-dir", default="build")
    c.add_argument("--set", dest="sets", action="append", default=[], metavar="ROLE.NAME=VALUE",
                   help="applied to every run (e.g. plant.delay=false)")

    a = sub.add_parser("analyze", help="print sampling zeros, zeros of Ga and |Zd/G| per phase")
    a.add_argument("--json", action="store_true", help="machine-readable output")
    a.add_argument("--set", dest="sets", action="append", default=[], metavar="controller.NAME=VALUE",
                   help="override a controller parameter (e.g. controller.Ts=0.0005)")

    k = sub.add_parser("check", help="FMU compliance checks beyond fmpy validate (one line per check)")
    k.add_argument("fmus", nargs="+", metavar="FMU")
    k.add_argument("--role", choices=("pattern", "controller", "plant"), help="also check this role's contract")
    k.add_argument("--json", action="store_true", help="machine-readable output")

    from drive.cli import add_drive_commands
    from .sweep import add_sweep_commands

    _EXTRA.update(add_drive_commands(sub))
    _EXTRA.update(add_sweep_commands(sub))

    i = sub.add_parser("identify", help="per-phase RLS identification of J and B from a log")
    i.add_argument("log", help="CSV with columns time,theta,tau,stance (s, rad, N m, 1/0)")
    i.add_argument("--json", action="store_true", help="machine-readable output")
    i.add_argument("--m-stance", type=_positive_float, default=70.5, help="stance gravity mass in kg (default 70.5)")
    i.add_argument("--l-stance", type=_positive_float, default=0.457, help="stance lever arm in m (default 0.457)")
    i.add_argument("--m-swing", type=_positive_float, default=11.0, help="swing gravity mass in kg (default 11.0)")
    i.add_argument("--l-swing", type=_positive_float, default=0.237, help="swing lever arm in m (default 0.237)")
    return p


class _Progress:
    """A one-line progress bar on stderr, shown only on a terminal and for runs over 2 s."""

    def __init__(self, label: str, enabled: bool):
        import time

        self.label, self.enabled, self.t0, self._time = label, enabled and sys.stderr.isatty(), None, time.monotonic
        self.shown = False

    def __call__(self, k: int, n: int) -> None:
        if not self.enabled:
            return
        now = self._time()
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


def _fmu_errors():
    from .contract import ContractError
    from .fmubuild import FmuBuildError
    from .master import FmuError

    return (ContractError, FmuError, FmuBuildError, ValueError, FileNotFoundError)


def _cmd_simulate(args) -> int:
    from .simulate import make_setup, simulate_inprocess, write_outputs

    progress = _Progress("simulate", True)
    try:
        if args.engine == "inprocess":
            if args.plant or args.controller_fmu or args.pattern:
                raise CliError("--plant/--controller-fmu/--pattern need --engine fmu")
            result = simulate_inprocess(make_setup(args.controller, args.scenario, args.duration, args.sets),
                                        progress=progress)
        else:
            from .cosim import run_cosimulation

            fmus = {r: p for r, p in (("controller", args.controller_fmu), ("plant", args.plant),
                                       ("pattern", args.pattern)) if p}
            result = run_cosimulation(mode=args.controller, scenario=args.scenario, duration=args.duration,
                                      sets=args.sets, fmus=fmus, build_dir=args.build_dir, master=args.master,
                                      step_size=args.step_size, progress=progress)
    except _fmu_errors() as exc:
        raise CliError(str(exc)) from None
    finally:
        progress.close()
    paths = write_outputs(result, args.out, plot=not args.no_plot)
    _print_summary(result.summary, paths)
    return 0 if "error" not in result.summary else 1


def _cmd_build(args) -> int:
    from .build import build_all

    try:
        paths = build_all(args.out)
    except _fmu_errors() as exc:
        raise CliError(str(exc)) from None
    for name, path in paths.items():
        print(f"{name:<16} {path}")
    return 0


def _cmd_compare(args) -> int:
    from .compare import format_table, run_comparison, write_comparison

    try:
        seeds = tuple(int(s) for s in args.seeds.split(",") if s.strip())
    except ValueError:
        raise CliError(f"--seeds {args.seeds!r}: expected comma-separated integers") from None
    if not seeds:
        raise CliError("--seeds: give at least one seed")
    runner = None
    if args.engine == "fmu":
        from .cosim import run_cosimulation

        def runner(mode, scenario, duration, sets):
            return run_cosimulation(mode=mode, scenario=scenario, duration=duration, sets=sets,
                                    build_dir=args.build_dir).summary

    if args.scenario == "ideal":
        seeds = seeds[:1]  # nothing random in the ideal plant
    try:
        rows = run_comparison(args.scenario, seeds=seeds, duration=args.duration, extra_sets=args.sets, runner=runner,
                              progress=lambda text: logging.getLogger("gacpp.compare").info("%s", text))
    except _fmu_errors() as exc:
        raise CliError(str(exc)) from None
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
    from .check import check_fmu, format_report, to_json

    checks = []
    for path in args.fmus:
        checks += check_fmu(path, args.role)
    print(to_json(checks) if args.json else format_report(checks))
    failed = [c for c in checks if not c.ok]
    if not args.json:
        print(f"{len(checks) - len(failed)} checks ok, {len(failed)} failed")
    return 1 if failed else 0


def _cmd_analyze(args) -> int:
    from .analysis import analyze
    from .controller import ControllerConfig
    from .simulate import _apply, parse_assignment

    assignments = {}
    for text in args.sets:
        role, name, value = parse_assignment(text)
        if role != "controller":
            raise CliError(f"--set {text!r}: analyze takes controller parameters only")
        assignments[name] = value
    try:
        cfg = _apply(ControllerConfig(), "controller", assignments)
        cfg.validate()
    except ValueError as exc:
        raise CliError(str(exc)) from None
    result = analyze(cfg)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"Ts = {result['Ts']:g} s, Q cut-off {result['q_cutoff_hz']:g} Hz, alpha0 = {result['alpha0']:g}")
    for phase, d in result["phases"].items():
        print(f"\n{phase}: J = {d['J']:g} kg m^2, B = {d['B']:g} N m s/rad, p = {d['p']:.6f}")
        print(f"  sampling zero of G       {d['sampling_zero']:+.4f}")
        for form, z in d["zero_Ga"].items():
            print(f"  zero of Ga, {form + ' form':<11} {z:+.4f}")
        print("  |Zd/G|                  0.1 Hz     10 Hz")
        for name, v in d["zd_over_g"].items():
            print(f"    {name:<18} {v['0.1Hz']:9.5f} {v['10Hz']:9.5f}")
    return 0


def _cmd_identify(args) -> int:
    from .identify import format_table, identify_log, result_to_dict

    path = Path(args.log)
    if not path.is_file():
        raise CliError(f"log file not found: {path}")
    try:
        result = identify_log(path, m_stance=args.m_stance, l_stance=args.l_stance,
                              m_swing=args.m_swing, l_swing=args.l_swing)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if args.json:
        print(json.dumps(result_to_dict(result), indent=2))
    else:
        print(format_table(result))
    return 0


COMMANDS = {"simulate": _cmd_simulate, "build": _cmd_build, "compare": _cmd_compare, "check": _cmd_check,
            "analyze": _cmd_analyze, "identify": _cmd_identify}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if not args.verbose:  # FMU messages reach the user in the one error line; -v shows them all
        logging.getLogger("fmu_src").setLevel(logging.CRITICAL)
    if not args.command:
        parser.print_help()
        return 2
    try:
        if args.command in _EXTRA:
            try:
                return _EXTRA[args.command](args)
            except (ValueError, FileNotFoundError) as exc:
                raise CliError(str(exc)) from None
        return COMMANDS[args.command](args)
    except CliError as exc:
        print(f"gacpp {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gacpp {args.command}: interrupted", file=sys.stderr)
        return 130


def entry() -> None:
    """Console-script entry."""
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    entry()
