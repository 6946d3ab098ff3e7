"""``gacpp analyze`` and ``gacpp identify``: the loop's analysis per phase, and J and B from a log.

Each command imports its analysis when it runs (the command line's startup stays light).
"""

from __future__ import annotations

import json
from pathlib import Path

from gacpp.cli.common import CliError
from gacpp.core.controller import ControllerConfig
from gacpp.cosim.params import parse_assignment

__all__ = ["_cmd_analyze", "_cmd_identify"]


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
