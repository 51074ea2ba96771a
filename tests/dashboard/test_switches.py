"""The dashboard records each switch of the published terrain and whether it came at a foot contact."""

from __future__ import annotations

from exo_daemon.config import PAPER_TERRAINS
from exo_daemon.dashboard.client import SWITCHES_KEPT, DashboardState, render
from exo_daemon.zenoh_link import protocol as P


def mode(tick: int, terrain: int, **flags: bool) -> P.ModeMessage:
    return P.ModeMessage(terrain, 0.9, tick, 1, tick * 30_000_000, P.mode_flags(**flags))


def test_a_changed_terrain_is_a_switch_with_the_sample_s_contact_flag() -> None:
    state = DashboardState("exo", PAPER_TERRAINS)
    state.see_mode(mode(1, 0), 1.0)
    state.see_mode(mode(2, 0, at_contact=True), 1.03)  # a contact without a switch
    state.see_mode(mode(3, 1, at_contact=True), 1.06)
    state.see_mode(mode(4, 2), 1.09)
    state.see_mode(mode(5, 0, manual_override=True), 1.12)
    got = [(s.tick, s.old, s.new, s.at_contact, s.manual) for s in state.switches]
    assert got == [(3, 0, 1, True, False), (4, 1, 2, False, False), (5, 2, 0, False, True)]
    assert state.mode is not None and state.mode.tick == 5 and state.mode_at == 1.12
    frame = render(state, now=2.12)
    lines = [ln for ln in frame.splitlines() if ln.startswith("switch:")]
    assert (
        lines[0]
        == f"switch: {PAPER_TERRAINS[2]} -> {PAPER_TERRAINS[0]}  tick 5  not at a foot contact  MANUAL  1.0s ago"
    )
    assert (
        lines[2] == f"switch: {PAPER_TERRAINS[0]} -> {PAPER_TERRAINS[1]}  tick 3  at a foot contact  1.1s ago"
    )


def test_only_the_latest_switches_are_kept() -> None:
    state = DashboardState("exo", PAPER_TERRAINS)
    for k in range(3 * SWITCHES_KEPT):
        state.see_mode(mode(k, k % 2), float(k))
    assert len(state.switches) == SWITCHES_KEPT and state.switches[-1].tick == 3 * SWITCHES_KEPT - 1


def test_the_contact_flag_round_trips_and_old_receivers_keep_the_other_flags() -> None:
    msg = mode(7, 3, at_contact=True, fault=True)
    back = P.decode_mode(P.encode_mode(msg, len(PAPER_TERRAINS)), len(PAPER_TERRAINS))
    assert back.at_contact and back.fault and not back.manual_override
    assert back.flags & ~P.FLAG_AT_CONTACT == P.FLAG_FAULT
