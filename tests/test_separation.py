"""The separation guard (``planner/separation.py``; issue 16: two UAVs 4.9 m and 2.3 m apart,
minimum 15 m). Closed loops of the UAV model under fixed commands, with and without it."""

from __future__ import annotations

import numpy as np
import pytest

from planner.config import load_scenario
from planner.models import clip_input, uav_step
from planner.separation import guard_separation

pytestmark = pytest.mark.unit

SC = load_scenario("scenarios/paper.toml")
AF = SC.airframe
D_MIN = 15.0


def _fly(states: list[list[float]], commands: list[list[float]], guard: bool,
         seconds: float = 12.0, dt: float = 0.1) -> tuple[float, int]:
    """The smallest pair distance over the flight, and how many steps the guard acted."""
    s = {i: np.array(x, dtype=float) for i, x in enumerate(states)}
    closest, acted = np.inf, 0
    for _ in range(int(round(seconds / dt))):
        c = {i: np.array(commands[i], dtype=float) for i in s}
        if guard:
            changed = guard_separation(s, c, D_MIN, AF)
            c.update(changed)
            acted += bool(changed)
        for i in s:
            s[i] = uav_step(s[i], clip_input(c[i], AF), dt)
        p = np.stack([s[i][:3] for i in sorted(s)])
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(s)) * 1e9
        closest = min(closest, float(d.min()))
    return closest, acted


def test_a_head_on_pair_turns_apart_in_time() -> None:
    states = [[0.0, 0.0, 300.0, 0.0, 0.0], [300.0, 0.0, 300.0, 0.0, np.pi]]
    commands = [[25.0, 0.0, 0.0], [25.0, 0.0, 0.0]]
    assert _fly(states, commands, guard=False)[0] < 1.0  # they would meet
    closest, acted = _fly(states, commands, guard=True)
    assert closest >= D_MIN - 0.5 and acted > 0


def test_a_formation_flown_as_planned_is_left_alone() -> None:
    """Neighbours 40 m abeam on parallel tracks (the paper's slots), and a pair already inside
    the minimum that is opening: no command changes."""
    states = [[0.0, y, 300.0, 0.0, 0.3] for y in (-40.0, 0.0, 40.0)]
    commands = [[30.0, 0.0, 0.0]] * 3
    assert guard_separation({i: np.array(s) for i, s in enumerate(states)},
                            {i: np.array(c) for i, c in enumerate(commands)}, D_MIN, AF) == {}
    opening = {0: np.array([0.0, 0.0, 300.0, 0.0, np.pi / 2]),
               1: np.array([0.0, 10.0, 300.0, 0.0, np.pi / 2])}
    assert guard_separation(opening, {0: np.array([20.0, 0.0, 0.0]),
                                      1: np.array([30.0, 0.0, 0.0])}, D_MIN, AF) == {}


def test_random_encounters_keep_the_minimum_and_never_make_things_worse() -> None:
    """200 seeded three-UAV encounters (random places, headings, speeds and turns) that the
    guard can see coming: nobody inside 15 m within 2.5 s (a fixed wing turning at its
    0.4 rad/s limit cannot open a pair faster). Unguarded, many pairs pass inside 15 m;
    guarded, none does (a 0.5 m tolerance for the 0.1 s flight steps), and no case ends
    closer than unguarded."""
    rng = np.random.default_rng(16)
    cases = unguarded_conflicts = 0
    while cases < 200:
        states = [[*rng.uniform(-150, 150, 2), 300 + rng.uniform(-3, 3), 0.0,
                   rng.uniform(-np.pi, np.pi)] for _ in range(3)]
        p = np.array([s[:3] for s in states])
        if (np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(3) * 1e9).min() < 40.0:
            continue
        commands = [[rng.uniform(15, 40), 0.0, rng.uniform(-0.2, 0.2)] for _ in range(3)]
        if _fly(states, commands, guard=False, seconds=2.5)[0] < D_MIN:
            continue  # no time to turn
        free, _ = _fly(states, commands, guard=False)
        kept, _ = _fly(states, commands, guard=True)
        cases += 1
        unguarded_conflicts += free < D_MIN
        assert kept >= D_MIN - 0.5, (states, commands, kept)
        assert kept >= min(free, D_MIN) - 0.5, (states, commands, kept, free)
    assert unguarded_conflicts >= 10  # the cases do test something

