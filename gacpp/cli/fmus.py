"""``gacpp build``, ``gacpp package`` and ``gacpp check``: making, packaging and checking FMUs.

Each command imports the builders or the checks when it runs (the command line's startup stays light).
"""

from __future__ import annotations

import sys
from pathlib import Path

from gacpp.cli.common import CliError, _ensure_fmus, _maps, _output_folder
from gacpp.cosim.params import parse_assignment
from gacpp.cosim.roles import ROLES

__all__ = ["_cmd_build", "_cmd_package", "_cmd_check"]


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
