"""``sim-autopilot``: run the emulated PX4 + quadrotor on a UDP endpoint.

    sim-autopilot --listen udpin://127.0.0.1:14540 --emulator config/emulator/default.toml \\
        [--wind config/wind/fan_x.toml] [--lockstep] [--seed N] [--record truth.mcap]
        [--system-id N]
        [--signing-key KEY [--allow-unsigned HOST:PORT] [--allow-unsigned-sysid N]]
        [--link-loss P --link-dup P --link-reorder P --link-delay-ms MS [--link-seed N]]
        [--stats-json stats.json]

Port 0 picks a free port; one readiness line ``listening udpin://HOST:PORT`` is printed on
stdout once the socket is bound. Ctrl-C (SIGINT) or SIGTERM stops cleanly with exit code 0,
whatever signal mask the process inherited (a Ray worker, for one, starts its children with
SIGINT blocked: the stop request would wait for a kill).
``--stats-json`` writes the link counters at exit (frames accepted, rejected by reason, link
faults, signing); the signing key never appears in any output.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

import numpy as np

from sim_autopilot.config import load_emulator
from sim_autopilot.errors import SimAutopilotError
from sim_autopilot.mavlink.faults import FaultInjector, LinkFaults
from sim_autopilot.mavlink.signing import (
    Signing,
    SigningKeyError,
    UnsignedPolicy,
    load_signing_key,
    parse_endpoint_address,
)
from sim_autopilot.mavlink.transport import UdpTransport
from sim_autopilot.recording import TruthRecorder
from sim_autopilot.runtime import Emulator, RunOptions
from sim_autopilot.wind.config import load_wind
from windnav_config import add_config_dir_flag, config_path, use_config_dir

log = logging.getLogger("sim_autopilot")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sim-autopilot", description=__doc__.split("\n")[0])
    p.add_argument(
        "--listen",
        default="udpin://127.0.0.1:14540",
        help="udpin://HOST:PORT to listen (port 0: any free port) or "
        "udpout://HOST:PORT to send to a fixed peer, as PX4 SITL does",
    )
    p.add_argument(
        "--emulator",
        type=Path,
        default=None,
        help="emulator (truth) TOML file (default: emulator/default.toml of the config folder)",
    )
    p.add_argument(
        "--wind",
        type=Path,
        default=None,
        help="wind-field TOML file (default: the one the emulator file names)",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="advance time only when the client answers each 50 ms step",
    )
    p.add_argument(
        "--lockstep-timeout",
        type=float,
        default=1.0,
        metavar="S",
        help="wall seconds without an answer before pacing in real time",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    p.add_argument(
        "--system-id",
        type=int,
        default=1,
        metavar="N",
        help="MAVLink system id to answer from, 1..254 (PX4 SITL instance N-1 is system N)",
    )
    p.add_argument(
        "--payload",
        type=float,
        default=0.0,
        metavar="KG",
        help="added mass at start [kg] (also PARAM_SET SIM_PAYLOAD_KG in flight)",
    )
    p.add_argument("--record", type=Path, default=None, help="write truth to this MCAP file")
    p.add_argument("--force", action="store_true", help="overwrite an existing --record file")
    p.add_argument(
        "--duration",
        type=float,
        default=float("inf"),
        metavar="S",
        help="stop after this much simulated time [s]",
    )
    link = p.add_argument_group(
        "link faults (both directions, seeded; see sim_autopilot.mavlink.faults)"
    )
    link.add_argument("--link-loss", type=float, default=0.0, metavar="P", help="drop probability")
    link.add_argument(
        "--link-dup", type=float, default=0.0, metavar="P", help="duplication probability"
    )
    link.add_argument(
        "--link-reorder", type=float, default=0.0, metavar="P", help="reordering probability"
    )
    link.add_argument(
        "--link-delay-ms",
        type=float,
        default=0.0,
        metavar="MS",
        help="added latency [ms of simulated time]",
    )
    link.add_argument(
        "--link-seed",
        type=int,
        default=None,
        metavar="N",
        help="seed of the faults (default --seed)",
    )
    sign = p.add_argument_group("MAVLink 2 signing (see sim_autopilot.mavlink.signing)")
    sign.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        metavar="FILE",
        help="sign and require signatures; the file holds 64 hex characters, mode 600",
    )
    sign.add_argument(
        "--allow-unsigned",
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="with --signing-key: accept unsigned frames from this UDP source (repeatable)",
    )
    sign.add_argument(
        "--allow-unsigned-sysid",
        action="append",
        type=int,
        default=[],
        metavar="N",
        help="with --signing-key: accept unsigned frames claiming system id N, e.g. 245 for "
        "MAVSDK (anyone can claim it: trusted networks only; repeatable)",
    )
    p.add_argument(
        "--stats-json", type=Path, default=None, metavar="FILE", help="write link counters at exit"
    )
    add_config_dir_flag(p)
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _faults(args: argparse.Namespace) -> FaultInjector | None:
    faults = LinkFaults(
        loss=args.link_loss,
        duplicate=args.link_dup,
        reorder=args.link_reorder,
        delay_s=args.link_delay_ms / 1000.0,
    )
    if not faults.active:
        return None
    seed = args.seed if args.link_seed is None else args.link_seed
    rng = np.random.default_rng([seed, 0x11F])  # a stream of its own, apart from the physics
    return FaultInjector(faults, rng)


def _signing(args: argparse.Namespace) -> Signing | None:
    if args.signing_key is None:
        if args.allow_unsigned or args.allow_unsigned_sysid:
            raise SigningKeyError("--allow-unsigned needs --signing-key (unsigned is the default)")
        return None
    key = load_signing_key(args.signing_key)
    for sysid in args.allow_unsigned_sysid:
        if not 1 <= sysid <= 255:
            raise SigningKeyError(f"--allow-unsigned-sysid {sysid}: allowed range is 1..255")
    policy = UnsignedPolicy(
        addresses=frozenset(parse_endpoint_address(a) for a in args.allow_unsigned),
        system_ids=frozenset(args.allow_unsigned_sysid),
    )
    return Signing(key, policy)


def _write_stats(path: Path, transport: UdpTransport, emulator: Emulator | None) -> None:
    stats = transport.summary()
    if emulator is not None:
        stats["simulated_time_s"] = emulator.server.t
        stats["rejected_setpoints"] = emulator.server.rejected_setpoints
    path.write_text(json.dumps(stats, indent=2) + "\n")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    use_config_dir(args.config_dir)
    try:
        cfg = load_emulator(args.emulator or Path(config_path("emulator", "default.toml")))
        wind = load_wind(args.wind if args.wind is not None else Path(cfg.wind.file))
        transport = UdpTransport(
            args.listen, faults=_faults(args), signing=_signing(args), system_id=args.system_id
        )
    except SimAutopilotError as exc:  # anything else is a bug: it shows its traceback
        print(f"sim-autopilot: {exc}", file=sys.stderr)
        return 2
    if transport.signing is not None:
        log.info("signing on (key from %s)", args.signing_key)
    recorder = TruthRecorder(args.record, force=args.force) if args.record else None
    stopping = False

    def stop(signum: int, frame: FrameType | None) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    emulator: Emulator | None = None
    try:
        if recorder is not None:
            recorder.open()
        port = transport.open()
        emulator = Emulator(
            cfg,
            wind,
            transport,
            RunOptions(lockstep=args.lockstep, lockstep_timeout_s=args.lockstep_timeout),
            seed=args.seed,
            payload_kg=args.payload,
            recorder=recorder,
        )
        scheme = transport.scheme
        print(f"listening {scheme}://{transport.host}:{port}", flush=True)
        emulator.run(lambda: stopping, args.duration)
    except SimAutopilotError as exc:
        print(f"sim-autopilot: {exc}", file=sys.stderr)
        return 2
    finally:
        transport.close()
        if recorder is not None:
            recorder.close()
        st = transport.stats
        log.info(
            "frames accepted %d, rejected %d %s; datagrams sent %d",
            st.received,
            st.rejected,
            dict(sorted(st.by_reason.items())),
            st.sent,
        )
        if args.stats_json is not None:
            _write_stats(args.stats_json, transport, emulator)
    return 0


def entry() -> None:
    raise SystemExit(main())
