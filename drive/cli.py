"""Command line of the drive adapter: ``drive-emulator``, the emulated drive as a separate process.

``add_drive_commands(subparsers)`` adds the subcommands to an argparse parser and returns
``{name: handler}`` (each ``handler(args) -> int``); ``gacpp`` wires them in, and
``python -m gacpp.drive`` runs them on their own.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time

from gacpp.plants import SCENARIOS

from .profile import DEFAULT_GROUP, DEFAULT_PORT

__all__ = ["add_drive_commands", "main"]

EXAMPLES = """\
examples:
  drive-emulator                               node 1, walkon plant, udp_multicast 239.74.163.2:43113 (loopback)
  drive-emulator --channel 239.74.163.2:43200 --node-id 5 --scenario ideal --set seed=3
  drive-emulator --fault-at 2.0 --fault-code 0x4310    an over-temperature fault at plant time 2 s
  drive-emulator --interface socketcan --channel vcan0   any python-can interface (not loopback-confined)

The FMU reaches it with emulate=false, interface=udp_multicast, channel=GROUP:PORT (and
pacing=lockstep for a deterministic run; the emulator integrates one cycle period per SYNC).
It prints one 'ready' line on stdout, runs until SIGINT/SIGTERM (or --duration), then prints
one summary line.
"""


def _number(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def _code(text: str) -> int:
    try:
        v = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an error code such as 0x2310, got {text!r}") from None
    if not 0 < v <= 0xFFFF:
        raise argparse.ArgumentTypeError(f"expected an error code 0x0001..0xFFFF, got {text!r}")
    return v


def add_drive_commands(subparsers, parents=()) -> dict:
    """Add ``drive-emulator`` to an argparse subparsers object (with the ``parents`` parsers'
    options); returns ``{name: handler(args) -> int}``."""
    e = subparsers.add_parser(
        "drive-emulator", help="run the emulated CiA 402 knee drive as a separate process (udp_multicast, loopback)",
        description="The emulated CiA 402 knee drive (canopen LocalNode + plants.KneePlant) on a CAN bus.",
        epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter, parents=list(parents))
    e.add_argument("--interface", default="udp_multicast",
                   help="python-can interface (default udp_multicast, confined to the loopback interface)")
    e.add_argument("--channel", default=f"{DEFAULT_GROUP}:{DEFAULT_PORT}",
                   help=f"channel; udp_multicast: GROUP[:PORT] (default {DEFAULT_GROUP}:{DEFAULT_PORT})")
    e.add_argument("--bitrate", type=int, default=1_000_000, help="bit rate for real interfaces (default 1000000)")
    e.add_argument("--node-id", type=int, default=1, help="CANopen node id 1..127 (default 1)")
    e.add_argument("--object-dictionary", metavar="EDS", help="EDS/DCF to serve (default the knee drive's)")
    e.add_argument("--scenario", default="walkon", choices=SCENARIOS, help="plant scenario (default walkon)")
    e.add_argument("--set", dest="sets", action="append", default=[], metavar="NAME=VALUE",
                   help="a plants.KneePlantConfig field, e.g. seed=3 or delay=false (repeatable)")
    e.add_argument("--fault-at", type=_number, metavar="S", help="drive fault at this plant time (s)")
    e.add_argument("--fault-code", type=_code, default=0x2310, help="its error code (default 0x2310)")
    e.add_argument("--silent-at", type=_number, metavar="S", help="stop sending at this plant time (s)")
    e.add_argument("--silent-cycles", type=int, default=0, help="for this many SYNCs (default 0 = for good)")
    e.add_argument("--no-watchdog", dest="watchdog", action="store_false",
                   help="do not apply 0x6007 when RPDOs stop for longer than the event timer 0x1400:05")
    e.add_argument("--duration", type=_number, metavar="S", help="exit after this many wall-clock seconds")
    return {"drive-emulator": _cmd_emulator}


def _cmd_emulator(args) -> int:
    # python-can and canopen load only when the command runs: `gacpp --help` and every other
    # command stay fast, and work without the [drive] extra
    from .emulator import EmulatedDrive, EmulatorConfig, parse_options
    from .transport import open_bus

    name = "drive-emulator"
    try:
        _, plant = parse_options(";".join(args.sets))
        config = EmulatorConfig(scenario=args.scenario, plant=plant, fault_at=args.fault_at, fault_code=args.fault_code,
                                silent_at=args.silent_at, silent_cycles=args.silent_cycles, watchdog=args.watchdog)
        config.validate()
        if not 1 <= args.node_id <= 127:
            raise ValueError(f"--node-id {args.node_id}: expected 1..127")
        bus = open_bus(args.interface, args.channel, args.bitrate)
    except Exception as exc:  # ValueError, can.CanError, OSError: one line
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    try:
        drive = EmulatedDrive(bus, args.node_id, args.object_dictionary, config)
    except Exception as exc:
        bus.shutdown()
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        drive.start()
        print(f"{name}: node {args.node_id} ready on {getattr(bus, 'channel_info', args.interface)}, plant "
              f"{args.scenario}{'' if args.watchdog else ', no watchdog'}", flush=True)
        t_end = None if args.duration is None else time.monotonic() + args.duration
        while not stop.wait(0.05):
            if drive.error:
                print(f"{name}: error: {drive.error}", file=sys.stderr)
                return 1
            if t_end is not None and time.monotonic() >= t_end:
                break
        print(f"{name}: {drive.sync_count} SYNCs, plant time {drive.time:.6f} s, state "
              f"'{drive.state.name.lower()}'", flush=True)
        return 0
    finally:
        drive.close()
        for s, handler in previous.items():
            signal.signal(s, handler)


def main(argv: list[str] | None = None) -> int:
    """``python -m gacpp.drive COMMAND ...``."""
    parser = argparse.ArgumentParser(prog="python -m gacpp.drive", description="Drive adapter commands.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log details")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    handlers = add_drive_commands(sub)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if not args.command:
        parser.print_help()
        return 2
    return handlers[args.command](args)
