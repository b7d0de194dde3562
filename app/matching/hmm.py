"""Transition probabilities and the Viterbi decoder (Newson & Krumm 2009, with an odometer).

Transition, as in Newson & Krumm: ``p = exp(-|route - reference| / beta)`` (up to a constant).
Their reference is the great-circle distance between the two fixes; here it is the odometer
delta, the distance the vehicle actually drove between the fixes from its integrated speed.
The straight line is shorter than the route through every bend and its error is the difference
of two GNSS errors; the odometer is accurate to its scale error (~1 %), so a wrong neighbouring
road or a wrong direction stands out after a few metres of driving. ``beta`` grows by
``odometer_rel_tolerance`` of the delta to absorb that scale error over long gaps.

Route distance between state i (fix t) and state j (fix t+1), both measured in their direction
of travel from the segment's entry node:

- same segment and direction, and j not behind i by more than ``max_backtrack_m`` (GNSS noise
  while stopped): ``travel_j - travel_i``;
- otherwise: rest of i's segment + the segments of the shortest route on the turn graph
  (`app.roads.TurnGraph`: directed segments, turns at shared nodes, U-turns only at dead ends)
  + ``travel_j``. Routing on directed segments rather than node to node keeps the route from
  doubling back over a short segment at no cost, which GNSS noise would otherwise exploit. A
  U-turn in the middle of a segment or at a junction has no route and so no probability: the
  chain breaks there and a new one starts.

A transition whose ``|route - odometer|`` exceeds ``max_transition_cost`` * beta, or that has no
route, is impossible. When every transition into a fix is impossible, or a fix has no
candidates, the Viterbi chain breaks and a new one starts at the next fix with candidates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.matching.candidates import CandidateStates
from app.matching.routing import route_distances
from app.roads.network import RoadNetwork, TurnGraph

# Transitions are computed for this many steps at a time: bounds memory to ~(block, K, K).
BLOCK_STEPS = 1024


@dataclass(frozen=True)
class TransitionModel:
    """The parameters of the transition probability (see the module docstring)."""

    beta_m: float
    odometer_rel_tolerance: float
    max_backtrack_m: float
    max_cost: float


def transition_log_prob(
    network: RoadNetwork,
    states: CandidateStates,
    odo_fix_m: np.ndarray,
    t0: int,
    t1: int,
    model: TransitionModel,
) -> np.ndarray:
    """Log transition probabilities for the steps t -> t+1, t0 <= t < t1.

    Parameters
    ----------
    network : RoadNetwork
    states : CandidateStates, (T, K)
    odo_fix_m : (T,) odometer at each fix, metres.
    t0, t1 : int, steps to compute.
    model : TransitionModel

    Returns
    -------
    (t1 - t0, K, K) float64: [step, state at t, state at t+1], -inf where impossible.
    """
    n_steps = t1 - t0
    k = states.seg.shape[1]
    logp = np.full((n_steps, k, k), -np.inf)
    # Work on the pairs of real states only (padding is most of the (K, K) block).
    n_i = states.n_states[t0:t1]
    n_j = states.n_states[t0 + 1 : t1 + 1]
    valid = (np.arange(k)[None, :, None] < n_i[:, None, None]) & (
        np.arange(k)[None, None, :] < n_j[:, None, None]
    )
    b, ci, cj = np.nonzero(valid)
    if b.size == 0:
        return logp
    ti, tj = t0 + b, t0 + 1 + b
    seg_i, seg_j = states.seg[ti, ci], states.seg[tj, cj]
    dir_i, dir_j = states.direction[ti, ci], states.direction[tj, cj]
    trav_i, trav_j = states.travel_m[ti, ci], states.travel_m[tj, cj]
    d_odo = odo_fix_m[tj] - odo_fix_m[ti]
    beta = model.beta_m + model.odometer_rel_tolerance * d_odo
    slack = model.max_cost * beta

    same = (seg_i == seg_j) & (dir_i == dir_j) & (trav_j >= trav_i - model.max_backtrack_m)
    route = np.where(same, trav_j - trav_i, np.nan)
    len_i = network.length_m[seg_i]
    rest_i = len_i - trav_i
    # Longest turn-graph distance (which counts i's whole segment) that could still be within
    # the slack of the odometer.
    need = d_odo + slack - rest_i - trav_j + len_i
    other = np.flatnonzero(~same & (need >= 0))
    if other.size:
        state_i = TurnGraph.state(seg_i[other], dir_i[other])
        state_j = TurnGraph.state(seg_j[other], dir_j[other])
        dist = route_distances(network.turn_graph, state_i, state_j, need[other])
        # Back on the same directed segment behind the last position: only by driving round a
        # loop within one fix interval, which we do not model; impossible.
        dist[state_i == state_j] = np.inf
        route[other] = rest_i[other] - len_i[other] + dist + trav_j[other]
    with np.errstate(invalid="ignore"):
        cost = np.abs(route - d_odo) / beta
    ok = cost <= model.max_cost
    logp[b[ok], ci[ok], cj[ok]] = -cost[ok]
    return logp


def viterbi(
    network: RoadNetwork,
    states: CandidateStates,
    odo_fix_m: np.ndarray,
    model: TransitionModel,
) -> tuple[np.ndarray, np.ndarray]:
    """Most likely state per fix, chain by chain.

    Parameters
    ----------
    network : RoadNetwork
    states : CandidateStates, (T, K)
    odo_fix_m : (T,) odometer at the fixes, metres.
    model : TransitionModel

    Returns
    -------
    state : (T,) int64, column of the chosen state, -1 where unmatched.
    chain : (T,) int64, chain number (consecutive fixes of one chain are connected by possible
        transitions), -1 where unmatched.
    """
    n_fix, k = states.seg.shape
    # The recursion runs on Python floats: with a handful of states per fix a step is a few
    # dozen additions, and numpy's per-call overhead (about ten calls a step) is most of the
    # time. The arithmetic is numpy's: delta_i + logp_ij, the first i of the largest sum wins
    # (argmax), then + emission_j and - the step's top score.
    emission = states.log_emission.tolist()
    n_real = np.minimum(states.n_states, k).tolist()
    back = np.full((n_fix, k), -1, dtype=np.int64)
    back_t: list[int] = []  # the fixes whose row of `back` is set, and the rows
    back_rows: list[list[int]] = []
    ends: list[tuple[int, int]] = []  # (fix, state) where a chain ends
    ninf = -math.inf
    delta: list[float] = emission[0] if n_fix else []
    alive = bool(n_fix) and max(delta, default=ninf) > ninf
    for t0 in range(0, max(n_fix - 1, 0), BLOCK_STEPS):
        t1 = min(t0 + BLOCK_STEPS, n_fix - 1)
        logp = transition_log_prob(network, states, odo_fix_m, t0, t1, model)
        for t in range(t0, t1):
            nxt = emission[t + 1]
            if alive:
                # the real states only: padded rows have delta -inf, padded columns logp -inf
                # (they keep -inf and argmax 0)
                n_i, n_j = n_real[t], n_real[t + 1]
                step = logp[t - t0, :n_i, :n_j].tolist()
                new = [ninf] * k
                best = [0] * k
                for i in range(n_i):
                    d_i = delta[i]
                    if d_i == ninf:  # -inf + anything: never above the column's start
                        continue
                    row = step[i]
                    for j in range(n_j):
                        score = d_i + row[j]
                        if score > new[j]:
                            new[j] = score
                            best[j] = i
                new = [v + e for v, e in zip(new, nxt, strict=True)]
                top = max(new)
                if top > ninf:
                    back_t.append(t + 1)
                    back_rows.append(best)
                    delta = [v - top for v in new]  # keep the scores near 0 over long chains
                    continue
                ends.append((t, _first_argmax(delta)))
            delta = nxt
            alive = max(nxt, default=ninf) > ninf
    if alive:
        ends.append((n_fix - 1, _first_argmax(delta)))
    if back_t:
        back[back_t] = back_rows

    state = np.full(n_fix, -1, dtype=np.int64)
    chain = np.full(n_fix, -1, dtype=np.int64)
    rows = dict(zip(back_t, back_rows, strict=True))  # back[t] where set, else all -1
    for t_end, s_end in ends:
        t, s = t_end, s_end
        while True:
            state[t] = s
            row = rows.get(t)
            if row is None:
                break
            s = row[s]
            t -= 1
    _number_chains(state, back, chain)
    return state, chain


def _first_argmax(values: list[float]) -> int:
    """Index of the first largest value (``np.argmax`` of a list without NaN)."""
    return max(range(len(values)), key=values.__getitem__)


def _number_chains(state: np.ndarray, back: np.ndarray, chain: np.ndarray) -> None:
    """Chains in time order: a new chain where the chosen state has no predecessor."""
    on = state >= 0
    if not on.any():
        return
    prev_on = np.concatenate(([False], on[:-1]))
    linked = back[np.arange(state.size), np.maximum(state, 0)] >= 0
    starts = on & ~(prev_on & linked)
    chain[on] = (np.cumsum(starts) - 1)[on]
