"""Latencies of the CANopen cycle with the emulated drive: SYNC-to-TPDO and SYNC-to-RPDO.

The walking loop of the in-process GACPP controller and gait pattern drives the emulated CiA 402
drive through the client (``drive.DriveAdapter``), one cycle per 1-ms step; the client's
``time.perf_counter`` stamps give, per cycle k:

* SYNC-to-TPDO: from sending SYNC k until both TPDOs of that SYNC are in the master (the drive
  applies the RPDO, integrates the plant for one period, sends the TPDOs; the master's receive
  thread hands them over);
* SYNC-to-RPDO: from sending SYNC k until the RPDO of cycle k + 1 is sent (the above plus the
  controller step and the master's own work): the time a real drive waits for its next set-point
  after a SYNC, which must stay below the cycle period.

Prints ``name: value`` lines (median and p99 in ms, max, cycles over one period).

    python benchmarks/drive_latency.py [--cycles 1000] [--transport virtual|udp] [--pacing lockstep|wallclock]
                               [--scenario walkon|ideal] [--warmup 100]

``virtual``: the emulator in this process on python-can's virtual bus.  ``udp``: the emulator as a
separate process (``python -m drive drive-emulator``) over udp_multicast confined to loopback.
"""

from __future__ import annotations

import argparse
import math
import random
import signal
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, math.ceil(q * len(s)) - 1))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=1000, help="measured cycles (default 1000)")
    ap.add_argument("--warmup", type=int, default=100, help="cycles run before measuring (default 100)")
    ap.add_argument("--transport", choices=("virtual", "udp"), default="virtual")
    ap.add_argument("--pacing", choices=("lockstep", "wallclock"), default="lockstep")
    ap.add_argument("--scenario", choices=("walkon", "ideal"), default="walkon")
    args = ap.parse_args()

    # after the arguments: --help works without the [drive] extra (python-can, canopen)
    from gacpp.core.controller import GacppController
    from gacpp.cosim.inprocess import make_setup
    from gacpp.drive import AdapterConfig, DriveAdapter, DriveConfig, EmulatorConfig
    from gacpp.plants import GaitPattern

    setup = make_setup("gacpp", args.scenario, 1.0)
    h = setup.Ts
    proc = None
    if args.transport == "udp":
        channel = f"239.74.163.2:{random.Random().randrange(43200, 48000)}"
        proc = subprocess.Popen([sys.executable, "-m", "drive", "drive-emulator", "--channel", channel,
                                 "--scenario", args.scenario], cwd=ROOT, stdout=subprocess.PIPE, text=True)
        if "ready" not in proc.stdout.readline():
            proc.kill()
            raise SystemExit("the emulator process did not start")
        config = AdapterConfig(emulate=False, pacing=args.pacing,
                               drive=DriveConfig(interface="udp_multicast", channel=channel, tpdo_timeout=1.0))
    else:
        config = AdapterConfig(emulator=EmulatorConfig(scenario=args.scenario), pacing=args.pacing)
    adapter = DriveAdapter(config)
    try:
        adapter.connect()
        adapter.enable()
        ctrl, pattern = GacppController(setup.controller), GaitPattern(setup.gait)
        theta = adapter.sample().theta
        timings = adapter.client.timings = []
        misses = 0
        for k in range(args.warmup + args.cycles + 1):
            t = k * h
            ref, stance = pattern.reference(t)
            tau = ctrl.step(ref, theta, stance)
            s = adapter.step(t, h, tau, stance, False)
            misses += not s.comm_ok
            theta = s.theta
    finally:
        adapter.shutdown()
        if proc is not None:
            proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=10)
    rows = timings[args.warmup:]
    tpdo = [(c - b) * 1e3 for _, b, c in rows[:-1] if not math.isnan(c)]
    rpdo = [(rows[k + 1][0] - rows[k][1]) * 1e3 for k in range(len(rows) - 1)]
    period = h * 1e3
    print(f"transport: {args.transport} ({'emulator in this process' if proc is None else 'emulator process'})")
    print(f"pacing: {args.pacing}")
    print(f"cycles: {len(rpdo)}")
    print(f"missed_cycles: {misses}")
    print(f"sync_to_tpdo_median_ms: {statistics.median(tpdo):.3f}")
    print(f"sync_to_tpdo_p99_ms: {_percentile(tpdo, 0.99):.3f}")
    print(f"sync_to_tpdo_max_ms: {max(tpdo):.3f}")
    print(f"sync_to_rpdo_median_ms: {statistics.median(rpdo):.3f}")
    print(f"sync_to_rpdo_p99_ms: {_percentile(rpdo, 0.99):.3f}")
    print(f"sync_to_rpdo_max_ms: {max(rpdo):.3f}")
    print(f"sync_to_rpdo_over_one_period: {sum(r > period for r in rpdo)} of {len(rpdo)} (period {period:g} ms)")


if __name__ == "__main__":
    main()
