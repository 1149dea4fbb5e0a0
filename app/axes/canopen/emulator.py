"""An emulated CiA 402 position drive on ``canopen.LocalNode`` over python-can (``virtual`` by default).

Used by the tests and the bench of ``app.axes.canopen``, and by ``venibot axes emulate``
to rehearse the real-axes path without hardware. It behaves like a small EPOS4-like servo
as seen from the bus:

* CiA 301: SDO server (python-canopen ``LocalNode``), NMT slave with heartbeat
  producer (0x1017), EMCY producer, configurable PDO mapping (RPDO1–4 / TPDO1–4 with the
  CiA 301 procedure: disable COB-ID, count 0, entries, count, enable) — or no PDOs at all.
* CiA 402: the power state machine (transitions 2–12, 15, 16), modes 1 (profile
  position), 6 (homing) and 8 (cyclic synchronous position), HALT, quick stop with a
  deceleration ramp (0x6085), following error window (0x6065/0x6066).
* Position follows with a simple dynamic: velocity toward the setpoint with time
  constant ``time_constant_s`` and the profile/max velocity, integrated in counts.
* Fault injection: drive fault with EMCY, heartbeat loss, stalled motor, SDO abort on
  chosen objects, slow mode switch (0x6061 lags 0x6060), homing that ignores start
  while HALT is set or reports a homing error.

Several drives share one bus and one physics thread (a :class:`DriveBank`), so a test
with six drives costs a handful of threads. Every wait is bounded; ``close`` stops all.
"""

from __future__ import annotations

import collections
import contextlib
import math
import struct
import threading
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import can
import canopen
from canopen import objectdictionary as odm
from canopen.objectdictionary import ObjectDictionary, ODRecord, ODVariable
from canopen.sdo import SdoAbortedError

from app.axes.canopen.cia402 import Cia402State, Command, Od, decode_command

S = Cia402State

_FMT = {odm.UNSIGNED8: "B", odm.INTEGER8: "b", odm.UNSIGNED16: "H", odm.INTEGER16: "h", odm.UNSIGNED32: "I"}
_FMT[odm.INTEGER32] = "i"


def _var(name: str, index: int, sub: int, dtype: int, default: int, access: str = "rw") -> ODVariable:
    var = ODVariable(name, index, sub)
    var.data_type = dtype
    var.access_type = access
    var.default = default
    return var


def build_object_dictionary(node_id: int, pdo_configurable: bool = True) -> ObjectDictionary:
    """The drive's object dictionary (the subset of CiA 301/402 VeniBot uses)."""
    od = ObjectDictionary()
    od.node_id = node_id
    for index, name, dtype, default, access in (
        (0x1000, "Device type", odm.UNSIGNED32, 0x00020192, "ro"),  # CiA 402 servo drive
        (0x1001, "Error register", odm.UNSIGNED8, 0, "ro"),
        (0x1005, "COB-ID SYNC", odm.UNSIGNED32, 0x80, "rw"),
        (0x1006, "Communication cycle period", odm.UNSIGNED32, 0, "rw"),
        (0x1017, "Producer heartbeat time", odm.UNSIGNED16, 0, "rw"),
        (0x603F, "Error code", odm.UNSIGNED16, 0, "ro"),
        (0x6040, "Controlword", odm.UNSIGNED16, 0, "rw"),
        (0x6041, "Statusword", odm.UNSIGNED16, 0, "ro"),
        (0x605A, "Quick stop option code", odm.INTEGER16, 6, "rw"),
        (0x6060, "Modes of operation", odm.INTEGER8, 0, "rw"),
        (0x6061, "Modes of operation display", odm.INTEGER8, 0, "ro"),
        (0x6064, "Position actual value", odm.INTEGER32, 0, "ro"),
        (0x6065, "Following error window", odm.UNSIGNED32, 0, "rw"),
        (0x6066, "Following error time out", odm.UNSIGNED16, 0, "rw"),
        (0x607A, "Target position", odm.INTEGER32, 0, "rw"),
        (0x607C, "Home offset", odm.INTEGER32, 0, "rw"),
        (0x607F, "Max profile velocity", odm.UNSIGNED32, 1_000_000, "rw"),
        (0x6081, "Profile velocity", odm.UNSIGNED32, 10_000, "rw"),
        (0x6083, "Profile acceleration", odm.UNSIGNED32, 100_000, "rw"),
        (0x6084, "Profile deceleration", odm.UNSIGNED32, 100_000, "rw"),
        (0x6085, "Quick stop deceleration", odm.UNSIGNED32, 1_000_000, "rw"),
        (0x6098, "Homing method", odm.INTEGER8, 37, "rw"),
        (0x609A, "Homing acceleration", odm.UNSIGNED32, 100_000, "rw"),
    ):
        od.add_object(_var(name, index, 0, dtype, default, access))
    for index, name, members in (
        (0x607D, "Software position limit", (("Min", odm.INTEGER32, -(2**31)), ("Max", odm.INTEGER32, 2**31 - 1))),
        (0x6099, "Homing speeds", (("Switch", odm.UNSIGNED32, 10_000), ("Zero", odm.UNSIGNED32, 1_000))),
        (0x60C2, "Interpolation time period", (("Value", odm.UNSIGNED8, 4), ("Index", odm.INTEGER8, -3))),
    ):
        rec = ODRecord(name, index)
        rec.add_member(_var("Highest sub-index", index, 0, odm.UNSIGNED8, len(members), "ro"))
        for sub, (mname, dtype, default) in enumerate(members, start=1):
            rec.add_member(_var(mname, index, sub, dtype, default))
        od.add_object(rec)
    if pdo_configurable:
        for n in range(4):
            for comm, mapping, base in ((0x1400, 0x1600, 0x200), (0x1800, 0x1A00, 0x180)):
                rec = ODRecord(f"PDO comm {comm + n:04X}", comm + n)
                rec.add_member(_var("Highest sub-index", comm + n, 0, odm.UNSIGNED8, 2, "ro"))
                cob = (base + 0x100 * n + node_id) | (0 if n == 0 else 1 << 31)
                rec.add_member(_var("COB-ID", comm + n, 1, odm.UNSIGNED32, cob))
                rec.add_member(_var("Transmission type", comm + n, 2, odm.UNSIGNED8, 255))
                od.add_object(rec)
                rec = ODRecord(f"PDO map {mapping + n:04X}", mapping + n)
                # Factory mapping of PDO 1: controlword (RPDO) / statusword (TPDO) only.
                first = 0x60400010 if comm == 0x1400 else 0x60410010
                rec.add_member(_var("Count", mapping + n, 0, odm.UNSIGNED8, 1 if n == 0 else 0))
                for sub in range(1, 9):
                    rec.add_member(_var(f"Entry {sub}", mapping + n, sub, odm.UNSIGNED32, first if sub == 1 else 0))
                od.add_object(rec)
    return od


#: Objects the drive lets be mapped: RPDO (host -> drive) and TPDO (drive -> host).
_RPDO_MAPPABLE = {(0x6040, 0): 16, (0x607A, 0): 32, (0x6060, 0): 8}
_TPDO_MAPPABLE = {(0x6041, 0): 16, (0x6064, 0): 32, (0x6061, 0): 8, (0x603F, 0): 16}
_DTYPES = {
    (0x6040, 0): "H",
    (0x607A, 0): "i",
    (0x6060, 0): "b",
    (0x6041, 0): "H",
    (0x6064, 0): "i",
    (0x6061, 0): "b",
    (0x603F, 0): "H",
}


class EmulatedDrive:
    """One emulated axis. Create through :class:`DriveBank`."""

    def __init__(
        self,
        node_id: int,
        *,
        pdo_configurable: bool = True,
        time_constant_s: float = 0.004,
        max_velocity_counts_s: float = 200_000.0,
        homing_duration_s: float = 0.05,
        mode_switch_delay_s: float = 0.02,
        state_delay_s: float = 0.0,
        initial_position_counts: int = 0,
        ignore_homing_start: bool = False,
        fail_homing: bool = False,
        tpdo_maps_mode: bool = True,
    ) -> None:
        self.node_id = node_id
        self.pdo_configurable = pdo_configurable
        #: False: 0x6061 cannot be mapped into a TPDO (as on some drives).
        self.tpdo_maps_mode = tpdo_maps_mode
        self.time_constant_s = time_constant_s
        self.max_velocity_counts_s = max_velocity_counts_s
        self.homing_duration_s = homing_duration_s
        self.mode_switch_delay_s = mode_switch_delay_s
        self.state_delay_s = state_delay_s
        self.od = build_object_dictionary(node_id, pdo_configurable)
        self.node = canopen.LocalNode(node_id, self.od)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.lock = threading.RLock()
        # Drive state
        self.state = S.SWITCH_ON_DISABLED
        self.controlword = 0
        self.mode_requested = 0
        self.mode_display = 0
        self._mode_change_at: float | None = None
        self.position = float(initial_position_counts)
        self.velocity = 0.0
        self.target = float(initial_position_counts)
        self.pp_target: float | None = None
        self.error_code = 0
        self.homing_started_at: float | None = None
        self.homing_attained = False
        self.homing_error = False
        self.target_reached = True
        self._following_since: float | None = None
        self._pending_state: tuple[Cia402State, float] | None = None
        # Fault injection switches
        self.stalled = False
        self.fail_homing = fail_homing
        #: Like EPOS4: a homing start while HALT is set is accepted but never runs.
        self.ignore_homing_start = ignore_homing_start
        self.sdo_aborts: dict[tuple[int, int], int] = {}
        self.heartbeat_enabled = True
        #: False: alive (heartbeat, SDO) but sends no synchronous TPDO (a PDO mapping lost).
        self.tpdo_enabled = True
        #: Send each synchronous TPDO this many SYNCs late, its content latched at the SYNC
        #: it answers (a slow drive, a backed-up bus or a busy master).
        self.tpdo_latency_syncs = 0
        #: Answer none of the first N SYNCs received while OPERATIONAL (a drive slow to
        #: start its synchronous PDOs after NMT start).
        self.unanswered_first_syncs = 0
        self._late_tpdos: collections.deque[list[tuple[int, bytes]]] = collections.deque()
        # PDO runtime
        self._rpdo: dict[int, tuple[list[tuple[int, int, int]], int]] = {}  # cob -> (entries, type)
        self._rpdo_pending: dict[int, bytes] = {}  # synchronous RPDOs waiting for SYNC
        self._tpdo: list[tuple[int, int, list[tuple[int, int, int]]]] = []  # (cob, type, entries)
        self._sync_count = 0
        self._last_statusword = -1
        self.received_rpdo = 0
        self.bank: DriveBank | None = None

    # -- helpers -----------------------------------------------------------------
    def _get(self, index: int, sub: int = 0) -> int:
        """Stored parameter value (SDO-written or default)."""
        obj = self.od[index]
        var = obj if isinstance(obj, ODVariable) else obj[sub]
        raw = self.node.data_store.get(index, {}).get(sub)
        if raw is None:
            return int(var.default)
        return int(var.decode_raw(raw))

    def statusword(self) -> int:
        """Statusword for the current state (CiA 402 table) plus the mode bits."""
        base = {
            S.NOT_READY_TO_SWITCH_ON: 0x00,
            S.SWITCH_ON_DISABLED: 0x40,
            S.READY_TO_SWITCH_ON: 0x21,
            S.SWITCHED_ON: 0x23,
            S.OPERATION_ENABLED: 0x27,
            S.QUICK_STOP_ACTIVE: 0x07,
            S.FAULT_REACTION_ACTIVE: 0x0F,
            S.FAULT: 0x08,
        }[self.state]
        sw = base | (1 << 9)  # remote
        if self.state in (S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE):
            sw |= 1 << 4  # voltage enabled
        if self.target_reached:
            sw |= 1 << 10
        mode = self.mode_display
        if self.state is S.OPERATION_ENABLED:
            if mode == 8:
                sw |= 1 << 12  # drive follows the command value
            elif mode == 6:
                if self.homing_attained:
                    sw |= 1 << 12
                if self.homing_error:
                    sw |= 1 << 13
            elif mode == 1 and self.controlword & 0x10:
                sw |= 1 << 12  # setpoint acknowledge
        return sw

    def raise_fault(self, code: int, emcy: bool = True) -> None:
        """Enter FAULT (via fault reaction, transition 13/14) and send EMCY ``code``."""
        with self.lock:
            self.error_code = code
            self.state = S.FAULT
            self.velocity = 0.0
            self._following_since = None
        if emcy:
            self.node.emcy.send(code, 0x01)
        self._publish_change()

    def stop_heartbeat(self) -> None:
        """Go silent on the heartbeat (cable break at this drive)."""
        self.heartbeat_enabled = False
        self.node.nmt.stop_heartbeat()

    # -- SDO hooks -----------------------------------------------------------------
    def _on_read(self, index: int, subindex: int, od: ODVariable):
        with self.lock:
            if index == 0x6041:
                return self.statusword()
            if index == 0x6064:
                return int(round(self.position))
            if index == 0x6061:
                return self.mode_display
            if index == 0x603F:
                return self.error_code
            if index == 0x6040:
                return self.controlword
        return None

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        code = self.sdo_aborts.get((index, subindex))
        if code is not None:
            raise SdoAbortedError(code)
        value = od.decode_raw(data)
        with self.lock:
            if 0x1400 <= index <= 0x1403 or 0x1800 <= index <= 0x1803:
                if subindex == 1 and not value & (1 << 31):
                    self._check_pdo_valid(index)
            elif 0x1600 <= index <= 0x1603 or 0x1A00 <= index <= 0x1A03:
                comm = index - 0x200
                if self._get(comm, 1) & (1 << 31) == 0:
                    raise SdoAbortedError(0x08000022)  # mapping changed while PDO valid
                if subindex == 0:
                    self._check_mapping(index, value)
                elif value != 0:
                    key = (value >> 16, (value >> 8) & 0xFF)
                    allowed = _RPDO_MAPPABLE if index < 0x1A00 else _TPDO_MAPPABLE
                    if allowed.get(key) != value & 0xFF or (key == (0x6061, 0) and not self.tpdo_maps_mode):
                        raise SdoAbortedError(0x06040041)
            elif index == 0x6040:
                self._apply_controlword(int(value))
            elif index == 0x607A:
                self.target = float(value)
            elif index == 0x6060:
                self._request_mode(int(value))
        if 0x1400 <= index <= 0x1A03:
            # LocalNode stores the value after the callbacks; store it now so the
            # mapping can be re-read at once.
            self.node.data_store.setdefault(index, {})[subindex] = bytes(data)
            self._rebuild_pdos()

    def _check_mapping(self, index: int, count: int) -> None:
        bits = 0
        for sub in range(1, count + 1):
            entry = self._get(index, sub)
            bits += entry & 0xFF
        if count > 8 or bits > 64:
            raise SdoAbortedError(0x06040042)

    def _check_pdo_valid(self, comm: int) -> None:
        mapping = comm + 0x200
        if self._get(mapping, 0) > 8:
            raise SdoAbortedError(0x06040043)

    def _rebuild_pdos(self) -> None:
        if not self.pdo_configurable:
            return
        with self.lock:
            rpdo: dict[int, tuple[list[tuple[int, int, int]], int]] = {}
            tpdo: list[tuple[int, int, list[tuple[int, int, int]]]] = []
            for n in range(4):
                for comm, is_rx in ((0x1400 + n, True), (0x1800 + n, False)):
                    cob = self._get(comm, 1)
                    if cob & (1 << 31):
                        continue
                    mapping = comm + 0x200
                    entries = []
                    for sub in range(1, self._get(mapping, 0) + 1):
                        e = self._get(mapping, sub)
                        entries.append((e >> 16, (e >> 8) & 0xFF, e & 0xFF))
                    if is_rx:
                        rpdo[cob & 0x7FF] = (entries, self._get(comm, 2))
                    else:
                        tpdo.append((cob & 0x7FF, self._get(comm, 2), entries))
            old = set(self._rpdo)
            self._rpdo = rpdo
            self._tpdo = tpdo
        network = self.node.network
        for cob in old - set(rpdo):
            if cob in network.subscribers and self._on_rpdo in network.subscribers[cob]:
                network.unsubscribe(cob, self._on_rpdo)
        for cob in rpdo:
            network.subscribe(cob, self._on_rpdo)

    # -- PDO traffic -----------------------------------------------------------------
    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.node.nmt.state != "OPERATIONAL":
            return
        found = self._rpdo.get(can_id)
        if found is None:
            return
        entries, ttype = found
        if ttype <= 240:  # synchronous: acted upon at the next SYNC (CiA 301)
            with self.lock:
                self._rpdo_pending[can_id] = bytes(data)
            return
        self._apply_rpdo(entries, data)

    def _apply_rpdo(self, entries: list[tuple[int, int, int]], data: bytes) -> None:
        offset = 0
        with self.lock:
            self.received_rpdo += 1
            for index, sub, bits in entries:
                fmt = "<" + _DTYPES[(index, sub)]
                if offset + bits // 8 > len(data):
                    return
                (value,) = struct.unpack_from(fmt, data, offset)
                offset += bits // 8
                if index == 0x6040:
                    self._apply_controlword(value)
                elif index == 0x607A:
                    self.target = float(value)
                elif index == 0x6060:
                    self._request_mode(value)

    def _tpdo_payload(self, entries: list[tuple[int, int, int]]) -> bytes:
        out = b""
        for index, sub, _bits in entries:
            value = self._on_read(index, sub, None)
            out += struct.pack("<" + _DTYPES[(index, sub)], value)
        return out

    def on_sync(self) -> None:
        """SYNC received: update the physics and send the synchronous TPDOs."""
        if self.node.nmt.state != "OPERATIONAL":
            return
        with self.lock:
            pending, self._rpdo_pending = self._rpdo_pending, {}
            for cob, data in pending.items():
                if cob in self._rpdo:
                    self._apply_rpdo(self._rpdo[cob][0], data)
        self.step(time.monotonic())
        self._sync_count += 1
        if self._sync_count <= self.unanswered_first_syncs:
            return
        frames = []
        with self.lock:
            for cob, ttype, entries in self._tpdo:
                if 1 <= ttype <= 240 and self._sync_count % ttype == 0:
                    frames.append((cob, self._tpdo_payload(entries)))
        if not self.tpdo_enabled:
            return
        self._late_tpdos.append(frames)
        while len(self._late_tpdos) > max(0, self.tpdo_latency_syncs):
            for cob, payload in self._late_tpdos.popleft():
                self._send(cob, payload)

    def _publish_change(self) -> None:
        """Send event-driven TPDOs (type 254/255) when the statusword changed."""
        if self.node.nmt.state != "OPERATIONAL":
            return
        frames = []
        with self.lock:
            sw = self.statusword()
            if sw == self._last_statusword:
                return
            self._last_statusword = sw
            for cob, ttype, entries in self._tpdo:
                if ttype >= 254:
                    frames.append((cob, self._tpdo_payload(entries)))
        for cob, payload in frames:
            self._send(cob, payload)

    def _send(self, cob: int, payload: bytes) -> None:
        with contextlib.suppress(can.CanError, RuntimeError):  # bus gone: the drive is simply silent
            self.node.network.send_message(cob, payload)

    # -- CiA 402 behaviour -------------------------------------------------------------
    def _request_mode(self, mode: int) -> None:
        self.mode_requested = mode
        # The EPOS4 pitfall: 0x6061 reflects a new 0x6060 only after a while.
        self._mode_change_at = time.monotonic() + self.mode_switch_delay_s

    def _apply_controlword(self, cw: int) -> None:
        old = self.controlword
        self.controlword = cw
        command = decode_command(cw)
        state = self.state
        new = state
        if command is Command.FAULT_RESET:
            if state is S.FAULT and not old & 0x80:  # rising edge, transition 15
                new = S.SWITCH_ON_DISABLED
                self.error_code = 0
        elif state is S.FAULT or state is S.FAULT_REACTION_ACTIVE:
            new = state
        elif command is Command.DISABLE_VOLTAGE:
            if state in (S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE):
                new = S.SWITCH_ON_DISABLED  # 7, 9, 10, 12
        elif command is Command.QUICK_STOP:
            if state is S.OPERATION_ENABLED:
                new = S.QUICK_STOP_ACTIVE  # 11
            elif state in (S.READY_TO_SWITCH_ON, S.SWITCHED_ON):
                new = S.SWITCH_ON_DISABLED  # 7, 10
        elif command is Command.SHUTDOWN:
            if state in (S.SWITCH_ON_DISABLED, S.SWITCHED_ON, S.OPERATION_ENABLED):
                new = S.READY_TO_SWITCH_ON  # 2, 6, 8
        elif command is Command.SWITCH_ON:
            if state is S.READY_TO_SWITCH_ON:
                new = S.SWITCHED_ON  # 3
            elif state is S.OPERATION_ENABLED:
                new = S.SWITCHED_ON  # 5
        elif command is Command.ENABLE_OPERATION:
            if state is S.SWITCHED_ON:
                new = S.OPERATION_ENABLED  # 4
            elif state is S.QUICK_STOP_ACTIVE and self._get(0x605A) in (5, 6, 7, 8):
                new = S.OPERATION_ENABLED  # 16
        if new is not state:
            if self.state_delay_s > 0:
                # A repeated controlword (cyclic RPDO) does not restart the delay.
                if self._pending_state is None or self._pending_state[0] is not new:
                    self._pending_state = (new, time.monotonic() + self.state_delay_s)
            else:
                self._enter(new)
        # Mode-specific edges, only while enabled.
        if self.state is S.OPERATION_ENABLED and cw & 0x10 and not old & 0x10:
            if self.mode_display == 6 and not (cw & 0x100 and self.ignore_homing_start):
                self.homing_started_at = time.monotonic()
                self.homing_attained = False
                self.homing_error = False
                self.target_reached = False
            elif self.mode_display == 1:
                self.pp_target = self.target
                self.target_reached = False

    def _enter(self, new: Cia402State) -> None:
        if new is S.OPERATION_ENABLED:
            # Enabling holds the present position; a CSP target far away faults below.
            self.velocity = 0.0
            if self.mode_display != 8:
                self.target = self.position
        self.state = new

    def step(self, now: float) -> None:
        """Advance the physics to ``now`` (monotonic s)."""
        with self.lock:
            dt = now - getattr(self, "_last_step", now)
            self._last_step = now
            if self._pending_state is not None and now >= self._pending_state[1]:
                self._enter(self._pending_state[0])
                self._pending_state = None
            if self._mode_change_at is not None and now >= self._mode_change_at:
                self.mode_display = self.mode_requested
                self._mode_change_at = None
                if self.mode_display == 8:
                    self.target = self.position
            dt = min(max(dt, 0.0), 0.05)
            if self.state is S.OPERATION_ENABLED and not self.stalled:
                self._move(dt, now)
            elif self.state is S.QUICK_STOP_ACTIVE:
                decel = max(1.0, float(self._get(0x6085)))
                dv = decel * dt
                self.velocity = math.copysign(max(0.0, abs(self.velocity) - dv), self.velocity)
                self.position += self.velocity * dt
                if self.velocity == 0.0 and self._get(0x605A) in (1, 2, 3, 4):
                    self.state = S.SWITCH_ON_DISABLED  # option codes 1-4: stop, then transition 12
            else:
                self.velocity = 0.0
            if self.state is S.OPERATION_ENABLED and self.mode_display in (1, 8):
                self._check_following(now)
        self._publish_change()

    def _move(self, dt: float, now: float) -> None:
        mode = self.mode_display
        if mode == 8:
            goal = self.target
            vmax = self.max_velocity_counts_s
        elif mode == 1:
            goal = self.pp_target if self.pp_target is not None else self.position
            vmax = min(float(self._get(0x6081)), self.max_velocity_counts_s)
        elif mode == 6:
            if self.homing_started_at is not None and now - self.homing_started_at >= self.homing_duration_s:
                self.homing_started_at = None
                if self.fail_homing:
                    self.homing_error = True
                else:
                    # Home found: the actual position becomes the home offset.
                    self.position = float(self._get(0x607C))
                    self.target = self.position
                    self.homing_attained = True
                self.target_reached = True
            self.velocity = 0.0
            return
        else:
            self.velocity = 0.0
            return
        if self.controlword & 0x100:  # HALT
            self.velocity = 0.0
            return
        # First-order lag toward the goal (exact over dt), limited to vmax.
        step = (goal - self.position) * (1.0 - math.exp(-dt / self.time_constant_s))
        step = max(-vmax * dt, min(vmax * dt, step))
        self.position += step
        self.velocity = step / dt if dt > 0 else 0.0
        if abs(goal - self.position) < 1.0:
            self.target_reached = True
            if mode == 1:
                self.position = goal
        elif mode == 1:
            self.target_reached = False

    def _check_following(self, now: float) -> None:
        window = self._get(0x6065)
        if window == 0:
            return
        goal = self.target if self.mode_display == 8 else (self.pp_target or self.position)
        if abs(goal - self.position) > window and self.mode_display == 8:
            if self._following_since is None:
                self._following_since = now
            elif (now - self._following_since) * 1e3 > self._get(0x6066):
                self.lock.release()
                try:
                    self.raise_fault(0x8611)  # following error
                finally:
                    self.lock.acquire()
        else:
            self._following_since = None


class DriveBank:
    """Several emulated drives on one virtual channel, with one physics thread.

    Parameters
    ----------
    channel : str
        python-can ``virtual`` channel name shared with the backend under test (or the
        channel of ``bus_settings``).
    node_ids : iterable of int
    period_s : float
        Physics update period (s) between SYNCs.
    bus_settings : app.axes.canopen.bus.BusSettings, optional
        Open another python-can bus instead (``udp_multicast``, ``socketcan`` on a
        ``vcan`` channel, ...; python-can's config file and ``CAN_*`` variables apply, as
        for the backend). ``None``: the in-process ``virtual`` bus named ``channel``.
    **options
        Passed to every :class:`EmulatedDrive`; ``per_node`` maps node id to
        overrides.
    """

    def __init__(
        self,
        channel: str,
        node_ids: Iterable[int],
        period_s: float = 0.005,
        per_node: Mapping[int, Mapping] | None = None,
        bus_settings=None,
        **options,
    ) -> None:
        self.channel = channel
        self.bus_settings = bus_settings
        self.period_s = period_s
        self.drives: dict[int, EmulatedDrive] = {}
        per_node = per_node or {}
        for node_id in node_ids:
            kwargs = {**options, **per_node.get(node_id, {})}
            self.drives[node_id] = EmulatedDrive(node_id, **kwargs)
        self.network: canopen.Network | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def __getitem__(self, node_id: int) -> EmulatedDrive:
        return self.drives[node_id]

    def start(self) -> DriveBank:
        """Connect to the bus, boot every drive (boot-up message) and start physics."""
        if self.bus_settings is None:
            network = canopen.Network()
            network.NOTIFIER_CYCLE = 0.05
            network.connect(interface="virtual", channel=self.channel, receive_own_messages=False)
        else:
            from app.axes.canopen.bus import open_bus

            bus = open_bus(self.bus_settings)  # AxisConnectionError naming interface and channel
            network = canopen.Network(bus)
            network.NOTIFIER_CYCLE = 0.05
            try:
                network.connect()
            except Exception:
                bus.shutdown()
                raise
        self.network = network
        for drive in self.drives.values():
            drive.node = canopen.LocalNode(drive.node_id, drive.od) if drive.node.has_network() else drive.node
            network.add_node(drive.node)
            drive.bank = self
            drive._rpdo = {}
            drive._rebuild_pdos()
            drive.node.nmt.send_command(0x81)  # reset node: boot-up message, state INITIALISING
            drive.node.nmt.send_command(0x80)  # -> PRE-OPERATIONAL, heartbeat from 0x1017
            if not drive.heartbeat_enabled:
                drive.node.nmt.stop_heartbeat()
        network.subscribe(0x80, self._on_sync)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"emulated-drives-{self.channel}", daemon=True)
        self._thread.start()
        return self

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        for drive in self.drives.values():
            drive.on_sync()

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            now = time.monotonic()
            for drive in self.drives.values():
                drive.step(now)

    def close(self) -> None:
        """Stop physics, heartbeats and the bus (the drives go silent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for drive in self.drives.values():
            drive.node.nmt.stop_heartbeat()
        if self.network is not None:
            network, self.network = self.network, None
            network.NOTIFIER_SHUTDOWN_TIMEOUT = 2.0
            for node_id in list(network.nodes):
                del network[node_id]
            network.disconnect()
        # A fresh LocalNode on the next start (the old one keeps its stored parameters).
        for drive in self.drives.values():
            store = drive.node.data_store
            drive.node = canopen.LocalNode(drive.node_id, drive.od)
            drive.node.data_store = store
            drive.node.add_read_callback(drive._on_read)
            drive.node.add_write_callback(drive._on_write)

    def summary(self) -> dict[int, dict]:
        """Per node: CiA 402 state, actual position (counts) and RPDOs received."""
        return {
            node_id: {
                "state": drive.state.value,
                "position_counts": int(round(drive.position)),
                "received_rpdo": drive.received_rpdo,
            }
            for node_id, drive in self.drives.items()
        }

    def __enter__(self) -> DriveBank:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


class FrameRecorder:
    """Records every frame on a virtual channel (a second listener, as a bus analyser)."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.frames: list[can.Message] = []
        self._lock = threading.Lock()
        self._notifier = can.Notifier(self.bus, [self._on_message], timeout=0.05)

    def _on_message(self, msg: can.Message) -> None:
        with self._lock:
            self.frames.append(msg)

    def snapshot(self) -> list[can.Message]:
        with self._lock:
            return list(self.frames)

    def clear(self) -> None:
        with self._lock:
            self.frames.clear()

    def close(self) -> None:
        self._notifier.stop(timeout=2.0)
        self.bus.shutdown()

    def __enter__(self) -> FrameRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = [
    "DriveBank",
    "EmulatedDrive",
    "EmulationReport",
    "FrameRecorder",
    "Od",
    "build_object_dictionary",
    "occupied_nodes",
    "serve",
]


def occupied_nodes(bus_settings, node_ids: Iterable[int], timeout_s: float = 0.3) -> list[int]:
    """Node ids that already answer on the bus (an SDO upload of 0x1000, or a heartbeat).

    Emulating a node id that a real drive (or another emulator) already uses would put
    two answers on every request; :func:`serve` refuses such ids.

    Raises
    ------
    AxisConnectionError
        If the bus cannot be opened.
    """
    from app.axes.canopen.bus import open_bus

    ids = sorted({int(n) for n in node_ids})
    bus = open_bus(bus_settings)
    found: set[int] = set()
    try:
        for nid in ids:
            # Expedited SDO upload request of 0x1000:00 (device type), CiA 301.
            bus.send(
                can.Message(arbitration_id=0x600 + nid, data=[0x40, 0x00, 0x10, 0, 0, 0, 0, 0], is_extended_id=False)
            )
        deadline = time.monotonic() + timeout_s
        while len(found) < len(ids):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            msg = bus.recv(timeout=remaining)
            if msg is None:
                break
            for base in (0x580, 0x700):  # SDO response, heartbeat / boot-up
                nid = msg.arbitration_id - base
                if nid in ids:
                    found.add(nid)
    finally:
        bus.shutdown()
    return sorted(found)


@dataclass(frozen=True, slots=True)
class EmulationReport:
    """What :func:`serve` ran.

    Attributes
    ----------
    drives : dict[int, dict]
        :meth:`DriveBank.summary` at the end, by node id.
    interrupted : bool
        Ended by Ctrl-C (``KeyboardInterrupt``) rather than by ``stop`` or the duration.
    duration_s : float
        Wall-clock time the drives were on the bus, s.
    """

    drives: dict
    interrupted: bool
    duration_s: float


def serve(
    node_ids: Iterable[int],
    bus_settings,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    on_ready=None,
    **drive_options,
) -> EmulationReport:
    """Run emulated drives for ``node_ids`` until ``stop`` is set or ``duration_s`` passes.

    Parameters
    ----------
    node_ids : iterable of int
        CANopen node ids to emulate (1-127).
    bus_settings : app.axes.canopen.bus.BusSettings
        The bus to join (any python-can interface; ``virtual`` reaches this process only).
    duration_s : float, optional
        Run at most this long (s); ``None``: until ``stop`` (or Ctrl-C in the caller).
    stop : threading.Event, optional
    on_ready : callable, optional
        ``on_ready(bank)`` once every drive has booted.

    Returns
    -------
    EmulationReport
        The drives' states at the end; Ctrl-C ends the emulation normally (``interrupted``).

    Raises
    ------
    AxisError
        If a node id is outside 1-127 or already answers on the bus (nothing is started).
    AxisConnectionError
        If the bus cannot be opened.
    """
    from app.errors import AxisError

    ids = sorted({int(n) for n in node_ids})
    bad = [n for n in ids if not 1 <= n <= 127]
    if not ids or bad:
        raise AxisError(f"node ids {bad or ids} are not CANopen node ids 1-127; give at least one")
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise AxisError(f"emulation duration {duration_s!r} s must be a positive number")
    taken = occupied_nodes(bus_settings, ids)
    if taken:
        raise AxisError(
            f"node ids {taken} already answer on {bus_settings.interface or 'the configured interface'} "
            f"channel {bus_settings.channel!r}: real drives or another emulator use them; emulating them too would "
            "put two answers on the bus. Use a free channel or other node ids; nothing was started"
        )
    stop = stop if stop is not None else threading.Event()
    bank = DriveBank(str(bus_settings.channel or ""), ids, bus_settings=bus_settings, **drive_options)
    bank.start()
    started = time.monotonic()
    interrupted = False
    try:
        if on_ready is not None:
            on_ready(bank)
        end = math.inf if duration_s is None else started + duration_s
        while not stop.is_set():
            remaining = end - time.monotonic()
            if remaining <= 0:
                break
            stop.wait(min(remaining, 0.5))  # short waits: Ctrl-C is seen at once
    except KeyboardInterrupt:  # the normal end of an open-ended emulation
        interrupted = True
    finally:
        drives = bank.summary()
        bank.close()
    return EmulationReport(drives=drives, interrupted=interrupted, duration_s=time.monotonic() - started)


# -- helpers for tests, the bench and rehearsals ---------------------------------------
def write_canopen_toml(
    path,
    axes: Iterable[int] = (5, 6),
    node_ids: Mapping[int, int] | None = None,
    drive_extra: Mapping[int, str] | None = None,
    **top,
):
    """Write a small ``canopen.toml`` for ``axes`` (node id = axis unless overridden).

    ``top`` values are TOML top-level keys (strings quoted automatically).
    """
    axes = list(axes)
    settings = {
        "heartbeat_period_ms": 25,
        # Generous: the test machine is shared and a loaded scheduler delays heartbeats.
        "heartbeat_timeout_ms": 250,
        "feedback_timeout_ms": 250,
        # Emulated drives answer SDOs from this process's threads, late when it is starved.
        "sdo_timeout_s": 1.0,
        "state_timeout_s": 0.5,
        "mode_timeout_s": 0.5,
        "homing_order": sorted(axes, reverse=True),
        **top,
    }
    lines = []
    for key, value in settings.items():
        if isinstance(value, str):
            lines.append(f'{key} = "{value}"')
        else:
            lines.append(f"{key} = {value!r}".replace("(", "[").replace(")", "]"))
    for axis in axes:
        nid = (node_ids or {}).get(axis, axis)
        lines += ["", f"[drives.{axis}]", f"node_id = {nid}", "following_error_limit = 1.0"]
        if drive_extra and axis in drive_extra:
            lines.append(drive_extra[axis])
    path.write_text("\n".join(lines) + "\n")
    return path


def decode_controlwords(frames: Iterable[can.Message], node_id: int) -> list[tuple[float, int]]:
    """(timestamp s, controlword) of every RPDO1 frame to ``node_id``."""
    return [
        (m.timestamp, struct.unpack_from("<H", bytes(m.data))[0])
        for m in frames
        if m.arbitration_id == 0x200 + node_id and len(m.data) >= 2
    ]


def decode_targets(frames: Iterable[can.Message], node_id: int) -> list[tuple[float, int]]:
    """(timestamp s, target counts) of every RPDO2 (target position) frame to ``node_id``."""
    return [
        (m.timestamp, struct.unpack_from("<i", bytes(m.data))[0])
        for m in frames
        if m.arbitration_id == 0x300 + node_id and len(m.data) >= 4
    ]
