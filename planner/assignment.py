"""Which UAV flies to which formation slot (docs/formation.md#slot-assignment).

The formation numbers its slots (:func:`planner.formation.slot_offsets`: the outer ones first);
which UAV takes slot ``k`` is a choice. Kept by UAV number, a swarm that comes out of a sweep or
a loss in another order has UAVs that must pass one another to reach their slots: a UAV 55 m
behind its slot with its neighbour in the lane between them was held back by the separation
guard for 50 s, the swarm never assembled (a cued acquisition 600 m off, seed 12).

The assignment is CAPT's (Turpin, Michael and Kumar, 2014, *Concurrent assignment and planning
of trajectories for multiple robots*): the permutation ``π`` (slot ``k`` flown by UAV
``π(k)``) that minimises the sum of squared horizontal distances,

.. math:: π^* = \\arg\\min_π \\sum_k ‖p_{π(k)} − s_k‖^2 ,

For robots on straight paths that start and arrive together, CAPT proves the paths keep the
start's and the goals' spacing; fixed wings on turning paths whose assembly offsets shrink at
one rate (``gcs/pipeline.py``) get no such guarantee, only the order (a UAV behind another in
the same lane takes the rearmost of their slots), and the separation guard stays the last
check. A UAV keeps its own height (each flies at its own altitude whatever its slot, so the
height is no part of the cost): slot ``k`` may only go to a UAV whose height is within
``layer_m`` of the height the slot is flown at now, a window about it (a stacked swarm's
layers keep their order on the arc, which its separation rows were built for). The swarm
changes to a new assignment only when it is clearly better (:data:`KEEP_RATIO`,
:data:`KEEP_M2`), so that noise never swaps two UAVs that stand near their slots.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from planner.angles import FloatArray
from planner.formation import fit_frame

# a new assignment is taken when its cost is below this share of the current one's ...
KEEP_RATIO = 0.7
# ... and below it by at least this much (m²: 10 m of squared distance)
KEEP_M2 = 100.0
# what an assignment across height layers costs (never chosen while another exists)
ACROSS_LAYERS_M2 = 1e12


def assignment_costs(positions_m: FloatArray, slots_m: FloatArray, altitudes_m: FloatArray,
                     layer_m: float) -> FloatArray:
    """``C [I, I]``: ``C[k, j] = ‖p_j − s_k‖²`` horizontally for UAV ``j`` at ``positions_m
    [I, 3]`` to slot ``k`` at ``slots_m [I, 3]``, and :data:`ACROSS_LAYERS_M2` where the UAV's
    own height ``altitudes_m[j]`` is more than ``layer_m`` from the slot's ``slots_m[k, 2]``."""
    p = np.asarray(positions_m, dtype=float)
    s = np.asarray(slots_m, dtype=float)
    alt = np.asarray(altitudes_m, dtype=float)
    cost = np.sum((s[:, None, :2] - p[None, :, :2]) ** 2, axis=2)
    across = np.abs(s[:, 2][:, None] - alt[None, :]) > layer_m
    return np.where(across, ACROSS_LAYERS_M2, cost)


def best_assignment(positions_m: FloatArray, slots_m: FloatArray, altitudes_m: FloatArray,
                    layer_m: float) -> tuple[NDArray[np.int64], float]:
    """The permutation ``π [I]`` (slot ``k`` to UAV ``π[k]``) of least cost, and the cost."""
    cost = assignment_costs(positions_m, slots_m, altitudes_m, layer_m)
    rows, cols = linear_sum_assignment(cost)
    order = np.empty(len(rows), dtype=np.int64)
    order[rows] = cols
    return order, float(cost[rows, cols].sum())


def reassigned(positions_m: FloatArray, slots_m: FloatArray, altitudes_m: FloatArray,
               layer_m: float) -> NDArray[np.int64] | None:
    """The better assignment for UAVs at ``positions_m [I, 3]`` whose current one is the
    identity (UAV ``k`` in slot ``k``), or None to keep it: a new one only when its cost is
    below :data:`KEEP_RATIO` of the current one's and by at least :data:`KEEP_M2`."""
    cost = assignment_costs(positions_m, slots_m, altitudes_m, layer_m)
    current = float(np.trace(cost))
    order, best = best_assignment(positions_m, slots_m, altitudes_m, layer_m)
    if best < KEEP_RATIO * current and current - best >= KEEP_M2:
        return order
    return None


def assigned_fit(positions_m: FloatArray, altitudes_m: FloatArray, offsets_m: FloatArray,
                 guess_xyh: FloatArray, layer_m: float, heading_rad: float | None = None,
                 rounds: int = 3) -> tuple[NDArray[np.int64], FloatArray, float]:
    """The frame ``(x, y, θ)`` that puts the slot offsets ``offsets_m [I, 3]`` (target frame,
    the slots' heights in column 2) nearest the UAVs at ``positions_m [I, 2+]`` (their own
    heights ``altitudes_m [I]``, as :func:`assignment_costs`) when the UAVs may fly the slots
    in any order: the permutation ``π [I]`` (slot ``k`` to UAV ``π[k]``), the frame and the
    RMS distance left.

    Both are least-squares problems in the summed squared distance; they are alternated
    (:func:`best_assignment` to the current frame's slots, then
    :func:`planner.formation.fit_frame` of the assigned UAVs, at most ``rounds`` times, until
    the permutation repeats), which never raises the sum. Two starts: the identity's fit (so
    the result is never worse than fitting UAV ``k`` to slot ``k``, and a swarm that flies
    that order keeps its frame to the last bit) and the frame ``guess_xyh [3]`` (the
    estimate's). ``heading_rad`` fixes ``θ`` (one UAV fixes no heading).
    """
    p = np.asarray(positions_m, float)
    o = np.asarray(offsets_m, float)
    identity = np.arange(len(p), dtype=np.int64)
    best = (identity, *fit_frame(p[:, :2], o[:, :2], heading_rad))
    for start in (best[1], np.asarray(guess_xyh, float)[:3]):
        order, frame, rms = identity, start, float("inf")
        for _ in range(max(rounds, 1)):
            c, s = np.cos(frame[2]), np.sin(frame[2])
            slots = np.column_stack([frame[0] + c * o[:, 0] - s * o[:, 1],
                                     frame[1] + s * o[:, 0] + c * o[:, 1], o[:, 2]])
            new, _ = best_assignment(p, slots, altitudes_m, layer_m)
            if np.isfinite(rms) and np.array_equal(new, order):
                break
            order = new
            frame, rms = fit_frame(p[order, :2], o[:, :2], heading_rad)
        if rms < best[2]:
            best = (order, frame, rms)
    return best
