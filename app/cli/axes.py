"""``venibot axes``: drive the axes (simulated or CANopen) and print JSON.

Verbs: ``status``, ``home [AXIS ...]``, ``move AXIS=POS ...``, ``enable [AXIS ...]``,
``disable [AXIS ...]``, ``reset``, ``estop``. Every verb prints one JSON object with the
backend state and each axis's position; a fault, a limit error or a move that does not
reach its target exits with code 2 and a line naming the axis and the cause.

``emulate [AXIS ...]`` runs emulated CiA 402 drives (:mod:`app.axes.canopen.emulator`)
for the nodes of ``canopen.toml`` on a python-can bus until Ctrl-C or ``--seconds``;
``--emulate`` on the other verbs runs them inside the same command, on a private
in-process ``virtual`` bus, so the real-axes path can be rehearsed without hardware.

The simulator keeps its state between calls in ``$VENIBOT_STATE_DIR/sim_axes.json``
(default ``~/.local/state/venibot/sim_axes.json``) so that ``home``, ``move`` and
``status`` behave like one machine. The CANopen backend drives real motors and is
refused unless ``--real`` (or ``VENIBOT_ALLOW_REAL_AXES=1``) is given.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
from pathlib import Path

#: Default tolerance of ``move`` between target and final position, in the axis unit.
REACHED_TOLERANCE = 0.01
#: Environment variable that, set to 1, allows ``--axes canopen`` without ``--real``.
ALLOW_REAL_ENV = "VENIBOT_ALLOW_REAL_AXES"
#: Environment variable naming the directory of the simulator's state file.
STATE_DIR_ENV = "VENIBOT_STATE_DIR"
STATE_FILE_NAME = "sim_axes.json"

VERBS = ("status", "home", "move", "enable", "disable", "reset", "estop", "emulate")


def default_state_path() -> Path:
    """Where the simulator keeps its state between CLI calls."""
    base = os.environ.get(STATE_DIR_ENV)
    if base:
        return Path(base) / STATE_FILE_NAME
    return Path.home() / ".local" / "state" / "venibot" / STATE_FILE_NAME


def _target(text: str) -> tuple[int, float]:
    """Parse ``AXIS=POS`` (e.g. ``5=10`` or ``4=-12.5``)."""
    axis_text, sep, value_text = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"target {text!r} must be AXIS=POSITION, e.g. 5=10")
    try:
        axis = int(axis_text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"axis {axis_text!r} in {text!r} is not an axis number 1–6") from None
    if not 1 <= axis <= 6:
        raise argparse.ArgumentTypeError(f"axis {axis} in {text!r} is not an axis number 1–6")
    try:
        value = float(value_text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"position {value_text!r} in {text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"position {value_text!r} in {text!r} is not a finite number")
    return axis, value


def _axis(text: str) -> int:
    try:
        axis = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an axis number 1–6") from None
    if not 1 <= axis <= 6:
        raise argparse.ArgumentTypeError(f"{axis} is not an axis number 1–6")
    return axis


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return value


def _common_options() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("backend")
    g.add_argument("--axes", choices=("sim", "canopen"), default="sim", help="axes backend (default: sim)")
    g.add_argument("--config", metavar="PATH", help="axes.toml with the axis limits (default: shipped)")
    g.add_argument("--rate", type=_positive, metavar="HZ", help="control rate (default: control_rate_hz of axes.toml)")
    g.add_argument("--timeout", type=_positive, metavar="S", help="longest wait for the command (s)")
    g.add_argument(
        "--state-file", metavar="PATH", help=f"simulator state file (default: ${STATE_DIR_ENV}/sim_axes.json)"
    )
    can = common.add_argument_group("CANopen (with --axes canopen --real)")
    can.add_argument("--can-interface", metavar="NAME", help="python-can interface (socketcan, pcan, virtual, ...)")
    can.add_argument("--can-channel", metavar="CH", help="python-can channel (can0, PCAN_USBBUS1, ...)")
    can.add_argument("--can-bitrate", type=int, metavar="BIT_S", help="CAN bit rate in bit/s")
    can.add_argument("--can-config", metavar="PATH", help="python-can config file")
    can.add_argument("--canopen-config", metavar="PATH", help="per-drive CANopen TOML (node ids, counts, homing)")
    can.add_argument(
        "--real",
        action="store_true",
        help=f"confirm that real motors may move (or set {ALLOW_REAL_ENV}=1); required for --axes canopen",
    )
    can.add_argument(
        "--emulate",
        action="store_true",
        help="run emulated CiA 402 drives for the canopen.toml nodes inside this command (implies --axes canopen; "
        "a private in-process virtual bus unless --can-interface is given, which then still needs --real)",
    )
    return common


def _can_options() -> argparse.ArgumentParser:
    can = argparse.ArgumentParser(add_help=False)
    g = can.add_argument_group("bus")
    g.add_argument(
        "--can-interface", metavar="NAME", help="python-can interface (virtual, udp_multicast, socketcan...)"
    )
    g.add_argument("--can-channel", metavar="CH", help="python-can channel (e.g. a virtual channel name, vcan0)")
    g.add_argument("--can-bitrate", type=int, metavar="BIT_S", help="CAN bit rate in bit/s")
    g.add_argument("--can-config", metavar="PATH", help="python-can config file")
    g.add_argument(
        "--canopen-config", metavar="PATH", help="canopen.toml whose node ids are emulated (default: shipped)"
    )
    return can


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("axes", help="status, home, move, enable, disable, reset or E-stop the axes")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    common = _common_options()
    verbs.add_parser("status", parents=[common], help="print the state and positions")
    h = verbs.add_parser("home", parents=[common], help="home the axes (all by default)")
    h.add_argument("axes_list", nargs="*", type=_axis, metavar="AXIS")
    m = verbs.add_parser("move", parents=[common], help="plan with Ruckig and move, e.g. `move 5=10 6=20`")
    m.add_argument("targets", nargs="+", type=_target, metavar="AXIS=POS", help="target per axis, mm or deg")
    m.add_argument("--velocity-scale", type=_positive, default=1.0, help="fraction (0, 1] of max velocity")
    m.add_argument(
        "--tolerance",
        type=_positive,
        default=REACHED_TOLERANCE,
        help=f"largest |final - target| that counts as reached (default {REACHED_TOLERANCE}; never below half "
        "an encoder count)",
    )
    e = verbs.add_parser("enable", parents=[common], help="power the axes (all by default)")
    e.add_argument("axes_list", nargs="*", type=_axis, metavar="AXIS")
    d = verbs.add_parser("disable", parents=[common], help="remove power (all by default)")
    d.add_argument("axes_list", nargs="*", type=_axis, metavar="AXIS")
    verbs.add_parser("reset", parents=[common], help="clear faults and quick stop")
    verbs.add_parser("estop", parents=[common], help="quick-stop every axis")
    em = verbs.add_parser(
        "emulate",
        parents=[_can_options()],
        help="run emulated CiA 402 drives on a CAN bus until Ctrl-C or --seconds (no hardware)",
        description="Emulated EPOS4-like CiA 402 drives for the nodes of canopen.toml. python-can's `virtual` "
        "interface reaches only buses in the same process: to drive them from another shell use an interface "
        "that crosses processes (udp_multicast, socketcan on a vcan channel), or use --emulate on the other verbs.",
    )
    em.add_argument("axes_list", nargs="*", type=_axis, metavar="AXIS", help="axes to emulate (default: all)")
    em.add_argument(
        "--seconds", type=_positive, metavar="S", help="stop after S seconds (default: at Ctrl-C or SIGTERM)"
    )
    p.set_defaults(func=run)


def _backend_options(args: argparse.Namespace, config) -> dict:
    if args.axes == "sim":
        path = Path(args.state_file) if args.state_file else default_state_path()
        return {"config": config, "state_path": path}
    return {
        "config": config,
        # The --real / VENIBOT_ALLOW_REAL_AXES guard in run() has passed by now.
        "real": True,
        "can_interface": args.can_interface,
        "can_channel": args.can_channel,
        "can_bitrate": args.can_bitrate,
        "can_config": args.can_config,
        "canopen_config": args.canopen_config,
    }


def run(args: argparse.Namespace) -> int:
    if args.verb == "emulate":
        return _emulate_verb(args)
    with contextlib.ExitStack() as stack:
        if args.emulate:
            stack.enter_context(_emulated_drives(args))
        return _run_backend(args)


def _emulation_nodes(canopen_config: str | None, axes: list[int] | None) -> dict[int, int]:
    """Axis -> node id of the drives to emulate (all of canopen.toml by default)."""
    from app.axes.canopen.config import load_canopen_config
    from app.errors import AxisError

    cfg = load_canopen_config(canopen_config)
    if axes:
        missing = [a for a in axes if a not in cfg.drives]
        if missing:
            raise AxisError(
                f"axes {missing} have no drive in {cfg.path or 'canopen.toml'}; it has {sorted(cfg.drives)}"
            )
    return {a: d.node_id for a, d in sorted(cfg.drives.items()) if not axes or a in axes}


def _bus_settings(args: argparse.Namespace):
    from app.axes.canopen.bus import BusSettings

    return BusSettings(
        interface=args.can_interface, channel=args.can_channel, bitrate=args.can_bitrate, config_path=args.can_config
    )


def _emulate_verb(args: argparse.Namespace) -> int:
    import sys

    from app.axes.canopen.bus import resolve_bus_config
    from app.axes.canopen.emulator import serve

    nodes = _emulation_nodes(args.canopen_config, args.axes_list or None)
    settings = _bus_settings(args)
    cfg = resolve_bus_config(settings)  # AxisConnectionError if no interface is configured anywhere
    where = f"{cfg.get('interface')} channel {cfg.get('channel')!r}"
    if cfg.get("interface") == "virtual":
        print(
            "note: python-can's virtual bus reaches only this process; from another shell use udp_multicast or "
            "socketcan (vcan), or add --emulate to the axes command",
            file=sys.stderr,
        )

    def ready(bank) -> None:
        until = f"for {args.seconds:g} s" if args.seconds else "until Ctrl-C"
        print(f"emulating nodes {sorted(nodes.values())} on {where} {until}", file=sys.stderr, flush=True)

    report = serve(nodes.values(), settings, duration_s=args.seconds, on_ready=ready)
    by_node = {n: a for a, n in nodes.items()}
    out = {
        "command": "emulate",
        "interface": cfg.get("interface"),
        "channel": cfg.get("channel"),
        "interrupted": report.interrupted,
        "duration_s": round(report.duration_s, 3),
        "drives": {str(by_node[n]): {"node_id": n, **info} for n, info in report.drives.items()},
    }
    print(json.dumps(out, indent=2))
    return 0


@contextlib.contextmanager
def _emulated_drives(args: argparse.Namespace):
    """Emulated drives for ``--emulate``, for the lifetime of one command."""
    import uuid

    from app.axes.canopen.emulator import DriveBank, occupied_nodes
    from app.errors import AxisError

    args.axes = "canopen"
    if args.can_interface in (None, "virtual"):
        # A private in-process bus: nothing outside this command is on it, no motor can move.
        args.can_interface = "virtual"
        args.can_channel = args.can_channel or f"venibot-emulate-{uuid.uuid4().hex[:8]}"
        args.real = True
    elif not (args.real or os.environ.get(ALLOW_REAL_ENV) == "1"):
        raise AxisError(
            f"refusing --emulate on {args.can_interface}: that bus may carry real drives; add --real (or set "
            f"{ALLOW_REAL_ENV}=1) once you are sure it does not"
        )
    nodes = _emulation_nodes(args.canopen_config, None)
    settings = _bus_settings(args)
    taken = occupied_nodes(settings, nodes.values())
    if taken:
        raise AxisError(f"--emulate: node ids {taken} already answer on the bus; nothing was started")
    bank = DriveBank(str(args.can_channel or ""), nodes.values(), bus_settings=settings).start()
    try:
        yield bank
    finally:
        bank.close()


def _run_backend(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from app.axes import create_backend
    from app.config import load_axes_config
    from app.errors import AxisError

    if args.axes == "canopen" and not (args.real or os.environ.get(ALLOW_REAL_ENV) == "1"):
        # Checked before any bus is opened: a typo must never move real motors.
        raise AxisError(
            f"refusing to drive real axes: `--axes canopen` moves motors; add --real (or set {ALLOW_REAL_ENV}=1) "
            "once the robot is clear and the E-stop is at hand"
        )
    config = load_axes_config(args.config)
    if args.rate is not None:
        config = replace(config, control_rate_hz=float(args.rate))
    backend = create_backend(args.axes, **_backend_options(args, config))
    try:
        try:
            backend.connect()
        except AxisError:
            if args.verb == "estop":  # an E-stop must go out even if connecting fails
                backend.quick_stop("E-stop from the command line (connect failed)")
            raise
        out = _VERBS[args.verb](backend, args, config)
    except KeyboardInterrupt:
        backend.quick_stop("interrupted from the command line (Ctrl-C)")
        raise
    finally:
        backend.close()
    failure = out.pop("_failure", None)
    print(json.dumps(out, indent=2))
    if failure is not None:
        raise failure
    return 0


def _report(verb: str, status, backend, config, **extra) -> dict:
    out = {"command": verb, **status.to_dict()}
    out["positions"] = {str(a): s.position for a, s in status.axes.items()}
    out["units"] = {str(a): config.axes[a].unit for a in status.axes if a in config.axes}
    note = getattr(backend, "state_note", "")
    if note:
        out["note"] = note
    out.update(extra)
    return out


def _require_operational(backend, what: str) -> None:
    from app.axes.base import BackendState
    from app.errors import AxisFaultError

    status = backend.status()
    if status.state in (BackendState.FAULT, BackendState.QUICK_STOP):
        axis = next((a for a, s in status.axes.items() if s.fault), None)
        raise AxisFaultError(
            f"cannot {what}: axes are in {status.state.value}"
            + (f" ({status.message})" if status.message else "")
            + "; run `venibot axes reset` after checking the robot",
            axis,
        )
    if status.state is BackendState.DISABLED:
        backend.enable()


def _failure_for(status, default_axis: int | None, what: str):
    from app.axes.base import MotionOutcome
    from app.errors import AxisFaultError, AxisTimeoutError

    axis = next((a for a, s in status.axes.items() if s.fault), default_axis)
    cause = status.message or status.outcome.value
    if status.outcome is MotionOutcome.TIMED_OUT:
        return AxisTimeoutError(f"{what} timed out: {cause}", axis)
    return AxisFaultError(f"{what} ended {status.outcome.value}: {cause}", axis)


def _status(backend, args, config) -> dict:
    return _report("status", backend.status(), backend, config)


def _home(backend, args, config) -> dict:
    from app.axes.base import MotionOutcome

    _require_operational(backend, "home")
    axes = args.axes_list or None
    timeout_s = args.timeout or 60.0
    backend.home(axes, timeout_s=timeout_s)
    outcome = backend.wait(timeout_s + 5.0)
    status = backend.status()
    out = _report("home", status, backend, config)
    if outcome is not MotionOutcome.SUCCEEDED:
        out["_failure"] = _failure_for(status, (axes or [None])[0], "homing")
    return out


def _move(backend, args, config) -> dict:
    from app.axes.base import MotionOutcome
    from app.errors import AxisError
    from app.planning import plan_move

    targets: dict[int, float] = {}
    for axis, value in args.targets:
        if axis in targets:
            raise AxisError(f"axis {axis} is given twice ({targets[axis]:g} and {value:g}); give each axis once", axis)
        targets[axis] = value
    if args.velocity_scale > 1.0:
        raise AxisError(f"--velocity-scale {args.velocity_scale:g} must be at most 1")
    start = backend.status()
    current = {a: start.axes[a].position for a in targets if a in start.axes}
    # Plan (and so validate every target against the travel) before enabling anything.
    traj = plan_move(current, targets, config, velocity_scale=args.velocity_scale)
    _require_operational(backend, "move")
    backend.follow(traj)
    timeout_s = args.timeout or traj.duration_s + 10.0
    outcome = backend.wait(timeout_s)
    status = backend.status()
    errors = {str(a): status.axes[a].position - t for a, t in targets.items()}
    # No axis can be read closer than half an encoder count (0.02 deg on axis 4).
    tolerance = {str(a): max(args.tolerance, 0.5001 / config.axes[a].encoder_counts_per_unit) for a in targets}
    reached = outcome is MotionOutcome.SUCCEEDED and all(abs(errors[a]) <= tolerance[a] for a in errors)
    out = _report(
        "move",
        status,
        backend,
        config,
        targets={str(a): t for a, t in targets.items()},
        error_to_target=errors,
        tolerance=tolerance,
        reached=reached,
        plan_duration_s=traj.duration_s,
    )
    if not reached:
        worst = max(targets, key=lambda a: abs(status.axes[a].position - targets[a]))
        if outcome is MotionOutcome.SUCCEEDED:
            out["_failure"] = AxisError(
                f"axis {worst} ended {errors[str(worst)]:+.4g} from its target {targets[worst]:g}, "
                f"beyond the tolerance {tolerance[str(worst)]:g}",
                worst,
            )
        else:
            out["_failure"] = _failure_for(status, worst, "move")
    return out


def _enable(backend, args, config) -> dict:
    backend.enable(args.axes_list or None)
    return _report("enable", backend.status(), backend, config)


def _disable(backend, args, config) -> dict:
    backend.disable(args.axes_list or None)
    return _report("disable", backend.status(), backend, config)


def _reset(backend, args, config) -> dict:
    backend.reset()
    return _report("reset", backend.status(), backend, config)


def _estop(backend, args, config) -> dict:
    backend.quick_stop("E-stop from the command line")
    backend.wait(args.timeout or 10.0)
    return _report("estop", backend.status(), backend, config)


_VERBS = {
    "status": _status,
    "home": _home,
    "move": _move,
    "enable": _enable,
    "disable": _disable,
    "reset": _reset,
    "estop": _estop,
}
