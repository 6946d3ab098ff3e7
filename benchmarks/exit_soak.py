"""Hosts that load the FMUs and exit normally, run many times: how many end with status 0.

    python benchmarks/exit_soak.py [--build build] [--fmpy 200] [--c-host 100] [--checker PATH --checker-runs 3]

* ``--fmpy N``: ``fmpy simulate build/GacppWalkOn.fmu`` N times, two at a time (the container keeps
  its three pythonfmu FMUs loaded until exit);
* ``--c-host N``: the C host of the tests (``tests/fmi2_host.c``, returning from main) over
  ``ExoKneePlant.fmu``, 100 steps, N times;
* ``--checker PATH``: the FMI Compliance Checker (built from its public source; not part of this
  project) with ``-k cs -h 0.001 -s 1`` on every FMU in the build folder.

Prints one line per host: the count of each exit status (a crash at exit shows as 134 or -6).
"""

from __future__ import annotations

import argparse
import collections
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import fmpy
from fmpy import read_model_description

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH")}
    env["PATH"] = str(BIN) + os.pathsep + env.get("PATH", "")
    return env


def soak_fmpy(container: Path, n: int, tmp: Path) -> collections.Counter:
    codes = collections.Counter()
    for i in range(0, n, 2):
        procs = [subprocess.Popen([str(BIN / "fmpy"), "simulate", str(container), "--output-file",
                                   str(tmp / f"fmpy{i + j}.csv")], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, env=_env()) for j in range(min(2, n - i))]
        for p in procs:
            codes[p.wait(timeout=300)] += 1
    return codes


def soak_c_host(fmu: Path, n: int, tmp: Path) -> collections.Counter:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise SystemExit("no C compiler")
    host = tmp / "host"
    subprocess.run([cc, "-std=c99", "-D_DEFAULT_SOURCE", "-O1", "-Wall", "-Wextra", "-Werror",
                    "-I", str(Path(fmpy.__file__).parent / "c-code"),
                    str(ROOT / "tests" / "fmi2_host.c"), "-o", str(host), "-ldl"], check=True)
    unzip = tmp / "fmu"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(unzip)
    md = read_model_description(str(unzip))
    var = {v.name: v for v in md.modelVariables}
    spec = ",".join(f"{var[name].type[0]}{var[name].valueReference}" for name in ("tau", "stance"))
    csv = tmp / "inputs.csv"
    csv.write_text(spec + "\n" + "".join(f"{-20.0 + 0.1 * k!r},{int(k < 50)}\n" for k in range(100)))
    out = f"R{var['theta'].valueReference}"
    binary = unzip / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    codes = collections.Counter()
    for _ in range(n):
        p = subprocess.run([str(host), str(binary), (unzip / "resources").as_uri(), md.guid, "0.001", "100",
                            str(csv), out, "-"], capture_output=True, env=_env(), cwd=tmp)
        codes[p.returncode] += 1
    return codes


def soak_checker(checker: str, fmus: list[Path], runs: int, tmp: Path) -> dict:
    out = {}
    for fmu in fmus:
        codes = collections.Counter()
        for _ in range(runs):
            p = subprocess.run([checker, "-k", "cs", "-h", "0.001", "-s", "1", "-o", str(tmp / "cc.csv"), str(fmu)],
                               capture_output=True, env=_env(), cwd=tmp)
            codes[p.returncode] += 1
        out[fmu.name] = codes
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--build", default=str(ROOT / "build"), help="folder with the built FMUs (gacpp build)")
    ap.add_argument("--fmpy", type=int, default=200, help="fmpy simulate runs of the container (0: none)")
    ap.add_argument("--c-host", type=int, default=100, help="C host runs over ExoKneePlant.fmu (0: none)")
    ap.add_argument("--checker", help="path of the FMU Compliance Checker binary (fmuCheck.linux64)")
    ap.add_argument("--checker-runs", type=int, default=3)
    args = ap.parse_args()
    build = Path(args.build)
    with tempfile.TemporaryDirectory(prefix="gacpp-exit-soak-") as tmp:
        tmp = Path(tmp)
        if args.fmpy:
            codes = soak_fmpy(build / "GacppWalkOn.fmu", args.fmpy, tmp)
            print(f"fmpy simulate GacppWalkOn.fmu, two at a time: exit status counts {dict(codes)}")
        if args.c_host:
            codes = soak_c_host(build / "ExoKneePlant.fmu", args.c_host, tmp)
            print(f"C host returning from main over ExoKneePlant.fmu: exit status counts {dict(codes)}")
        if args.checker:
            for name, codes in soak_checker(args.checker, sorted(build.glob("*.fmu")), args.checker_runs, tmp).items():
                print(f"FMU Compliance Checker on {name}: exit status counts {dict(codes)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
