"""A mission's phase, a pure decision each control step (docs/station.md#phases).

==============  =========================================================================
phase           the swarm
==============  =========================================================================
``acquire``     has no track: holds its course while returns are being confirmed into one,
                else sweeps the cue's region (:mod:`planner.search`)
``assemble``    has a track and flies to its slots; the track phase begins once every
                member stands within ``ASSEMBLED_M`` of its slot (its distance, height
                included, plus 30 m per radian of heading error), or 10 s after the
                assembly's references reached the slots (a formation the swarm cannot hold
                to 10 m, Table 2's case 4, still gets a track phase)
``track``       tracks in formation; back to ``assemble`` if the members end up farther
                than ``DISASSEMBLED_M`` (RMS) from their slots (a late vehicle joined far
                away)
``reacquire``   lost the track (no fix for ``tracker.lost_after_s``): follows its prediction
                while that is certain, then sweeps the predicted region; a fix resumes
                ``assemble`` (or ``track`` if still in slots)
``hold``        the mission ended: every vehicle to its end goal
==============  =========================================================================

Codes (``PHASE_CODES``) are what the recordings store, one per step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import StrEnum


class Phase(StrEnum):
    ACQUIRE = "acquire"
    ASSEMBLE = "assemble"
    TRACK = "track"
    REACQUIRE = "reacquire"
    HOLD = "hold"


PHASES = tuple(p.value for p in Phase)
PHASE_CODES = {p: k for k, p in enumerate(Phase)}
ASSEMBLED_M = 5.0
DISASSEMBLED_M = 30.0


def phase_spans(t_s: Sequence[float], codes: Sequence[float]) -> list[tuple[str, float, float]]:
    """The recorded phases as ``(phase, first step's time, last step's time)``, in order."""
    names = {k: p.value for p, k in PHASE_CODES.items()}
    spans: list[tuple[str, float, float]] = []
    for t, code in zip(t_s, codes, strict=True):
        name = names.get(int(code), "unknown")
        if spans and spans[-1][0] == name:
            spans[-1] = (name, spans[-1][1], float(t))
        else:
            spans.append((name, float(t), float(t)))
    return spans


def next_phase(phase: Phase, tracked: bool, lost: bool,
               slot_errors_m: Sequence[float] | None, assembled: bool = False) -> Phase:
    """The phase after ``phase`` for a step with (``tracked``) or without a track, ``lost``
    or not, each member ``slot_errors_m`` from its slot (None: no slots); ``assembled``:
    the assembly's references have reached the slots (what error is left is tracking)."""
    if phase is Phase.HOLD:
        return phase
    if not tracked:
        return Phase.ACQUIRE
    if lost:
        return Phase.REACQUIRE
    errors = [float(e) for e in slot_errors_m or ()]
    near = bool(errors) and max(errors) <= ASSEMBLED_M
    if phase is Phase.TRACK:
        far = bool(errors) and math.sqrt(sum(e * e for e in errors) / len(errors)) > (
            DISASSEMBLED_M)
        return Phase.ASSEMBLE if far else Phase.TRACK
    return Phase.TRACK if near or (assembled and phase is Phase.ASSEMBLE) else Phase.ASSEMBLE
