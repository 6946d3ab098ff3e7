"""The walking loop packaged two ways (container FMU and SSP), run by each tool, side by side.

For each scenario (the plant's `ideal` and `walkon`), the knee angle of every tool is compared
with the project's own loop (the master, Gauss-Seidel, `gacpp simulate`) on the same instants
t_1 .. t_n (4 s at 1 ms). The tools: the container FMU under fmpy (`fmpy simulate
build/GacppWalkOn.fmu`), the SSP under fmpy.ssp, under OSP libcosim and under Ecos (its command
line with no option but the step and stop time), all written by `gacpp package` as `gacpp build`
writes them (``PACKAGED_PARAMETERS``, baked into the packaged plant: its one-sample delay off,
because their Jacobi exchange is that delay), and the master's Jacobi scheme. Prints
``name: value`` lines: ``max_abs_dtheta_rad[tool,scenario]`` and ``rms_error_deg[tool,scenario]``.

docs/packaging.md explains each difference; `tests/test_packaging.py` reproduces each tool's
scheme.

    python benchmarks/packaged_systems.py [--build-dir DIR]
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np
from fmpy import simulate_fmu

from gacpp.cosim import ssp as ssp_tools
from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.fmu import packaging
from gacpp.fmu.registry import PACKAGED_PARAMETERS, ensure_built

H = 1e-3


def _rms_deg(theta, ref) -> float:
    return math.degrees(float(np.sqrt(np.mean((np.asarray(theta) - np.asarray(ref)) ** 2))))


def runs(fmus: dict, name: str, scenario: int, folder: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per tool: (theta, theta_ref) at t_1 .. t_n."""
    params = {"plant": {**PACKAGED_PARAMETERS["plant"], "scenario": scenario}}
    n = int(round(packaging.STOP_TIME / H))
    roles = packaging.role_paths(fmus)
    written = packaging.package_system(fmus, folder / f"p{scenario}", parameters=params)
    container, ssp = written["container"], written["ssp"]
    out = {}
    res = simulate_fmu(str(container), output_interval=H)  # rows t_0 .. t_n
    out["container (fmpy)"] = (res["theta"][1:n + 1], res["theta_ref"][1:n + 1])
    res = ssp_tools.run_ssp_fmpy(ssp, stop_time=n * H)  # row k: after step k, i.e. t_{k+1}
    out["SSP under fmpy.ssp"] = (res["plant.theta"][:n], res["pattern.theta_ref"][:n])
    try:
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

        log_output_level(CosimLogLevel.ERROR)
        res = ssp_tools.run_ssp_libcosim(ssp, stop_time=n * H, variables=["plant.theta", "pattern.theta_ref"])
        out["SSP under libcosim"] = (res["plant.theta"][:n], res["pattern.theta_ref"][:n])
    except ImportError:
        pass
    if ssp_tools.ecos_binary() is not None:
        res = ssp_tools.run_ssp_ecos(ssp, stop_time=n * H, step_size=H)  # row k: t_k, 6 decimals
        out["SSP under ecos"] = (res["plant.theta"][1:n + 1], res["pattern.theta_ref"][1:n + 1])
    for scheme in ("gauss-seidel", "jacobi"):
        data = run_cosimulation(duration=packaging.STOP_TIME + H, fmus=roles, master=scheme, scenario=name).data
        out[f"master, {scheme}"] = (data["theta"][1:n + 1], data["theta_ref"][1:n + 1])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--build-dir", default="build")
    args = ap.parse_args()
    fmus = ensure_built(args.build_dir)
    with tempfile.TemporaryDirectory(prefix="gacpp-packaged-") as tmp:
        for name, code in (("ideal", 0), ("walkon", 1)):
            table = runs(fmus, name, code, Path(tmp))
            ref = table["master, gauss-seidel"][0]
            for tool, (theta, theta_ref) in table.items():
                print(f"max_abs_dtheta_rad[{tool},{name}]: {float(np.max(np.abs(theta - ref))):.3g}")
                print(f"rms_error_deg[{tool},{name}]: {_rms_deg(theta, theta_ref):.4f}")


if __name__ == "__main__":
    main()
