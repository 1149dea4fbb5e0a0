"""The CiA 402 state table, as data and as the emulated drive executes it."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from app.axes.canopen.cia402 import (
    TRANSITIONS,
    Cia402State,
    Command,
    Controlword,
    Statusword,
    decode_command,
    next_transition,
    pdo_map_entry,
)
from app.axes.canopen.emulator import EmulatedDrive

S = Cia402State

#: Statuswords from the CiA 402 table (mode bits clear, voltage enabled where it is).
CANONICAL = {
    S.NOT_READY_TO_SWITCH_ON: 0x0000,
    S.SWITCH_ON_DISABLED: 0x0240,
    S.READY_TO_SWITCH_ON: 0x0231,
    S.SWITCHED_ON: 0x0233,
    S.OPERATION_ENABLED: 0x0237,
    S.QUICK_STOP_ACTIVE: 0x0217,
    S.FAULT_REACTION_ACTIVE: 0x021F,
    S.FAULT: 0x0208,
}


@pytest.mark.parametrize(("state", "word"), CANONICAL.items())
def test_canonical_statuswords_decode(state, word):
    assert S.from_statusword(word) is state


@given(st.integers(0, 0xFFFF))
def test_decoding_ignores_the_bits_the_table_masks(word):
    # Bits 4 and 7–15 never change the FSA state.
    assert S.from_statusword(word) is S.from_statusword(word & 0x6F)


@given(st.integers(0, 0xFFFF))
def test_enabled_decoding_requires_all_three_bits_and_no_quick_stop(word):
    if S.from_statusword(word) is S.OPERATION_ENABLED:
        assert word & (Statusword.READY_TO_SWITCH_ON | Statusword.SWITCHED_ON | Statusword.OPERATION_ENABLED) == 7
        assert word & Statusword.QUICK_STOP and not word & Statusword.FAULT


def test_commands_decode_to_themselves():
    for command in Command:
        assert decode_command(int(command)) is command
    assert decode_command(int(Command.ENABLE_OPERATION) | int(Controlword.HALT)) is Command.ENABLE_OPERATION
    assert decode_command(0x1F) is Command.ENABLE_OPERATION  # homing start keeps the state


@pytest.mark.parametrize("start", list(S))
@pytest.mark.parametrize("target", [S.OPERATION_ENABLED, S.SWITCH_ON_DISABLED])
def test_routes_reach_the_target_in_at_most_four_hops(start, target):
    state, hops = start, 0
    while state is not target:
        step = next_transition(state, target)
        if step is None:
            assert state in (S.NOT_READY_TO_SWITCH_ON, S.FAULT_REACTION_ACTIVE)  # drive moves on alone
            return
        number, command, nxt = step
        assert TRANSITIONS[(state, nxt)] == (number, command)
        state = nxt
        hops += 1
        assert hops <= 4


@pytest.mark.parametrize(("edge", "entry"), TRANSITIONS.items())
def test_emulated_drive_executes_the_transition_table(edge, entry):
    """Each commanded transition of the table, sent to the emulated drive, lands there."""
    frm, to = edge
    number, command = entry
    drive = EmulatedDrive(1)
    drive.state = frm
    drive.controlword = 0
    if number == 16:
        drive.node.data_store.setdefault(0x605A, {})[0] = (6).to_bytes(2, "little")
    drive._apply_controlword(int(command))
    assert drive.state is to, f"transition {number}: {frm.value} --0x{int(command):02X}--> {drive.state.value}"
    assert S.from_statusword(drive.statusword()) is to


def test_fault_reset_needs_a_rising_edge():
    drive = EmulatedDrive(1)
    drive.state = S.FAULT
    drive.controlword = 0x80
    drive._apply_controlword(0x80)  # bit 7 already high: no edge
    assert drive.state is S.FAULT
    drive._apply_controlword(0x00)
    drive._apply_controlword(0x80)
    assert drive.state is S.SWITCH_ON_DISABLED


def test_pdo_map_entry_layout():
    assert pdo_map_entry(0x6040, 0, 16) == 0x60400010
    assert pdo_map_entry(0x607A, 0, 32) == 0x607A0020
