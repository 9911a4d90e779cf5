"""A demonstration as strokes: its moves from rest to rest and the holds between them (the `strokes` model,
docs/segmentation.md, "Strokes").

A sample is still under a StillRule applied to speeds measured over a short window (sensor noise sample to sample is
not motion). A move is a run of moving samples that gets somewhere: the hand travels at least `min_span_m` or turns
at least `min_turn_rad`, or the fingers change by at least `min_fingers`; a shorter run (a sensor blip, a settling
twitch) belongs to the rest around it. A move has one peak of speed: where the hand slows almost to rest between two
peaks (under `dip_fraction` of both), it is two moves; so it is where the hand turns a corner slowly (under
`corner_fraction` of both peaks and `corner_speed_m_s`, its path turning by at least `corner_rad` between ways in
and out of at least `corner_min_m`): a move that stops for an instant and goes on another way (a carry, then the
slow descent onto the table) dips only to about half the slower move's speed at 10 Hz, the stop lying between two
samples. A move is also two where what moves changes: the hand arrives at the bottle and the fingers close at once
(the dips and corners look at the hand alone, so they never split a closing of the fingers). A rest of at least
`hold_s` between two moves is a hold, a stroke of its own (the user drinks, the water runs); a shorter pause
belongs to the move before it, the rest before the first move to that move, and the rest after the last stroke to
it. So the strokes tile the demonstration.

Each stroke is described by what it does, not where: how far the hand travels along each axis of the base frame,
how far it turns about each, how much the fingers change, every magnitude saturating (x / (x + scale)), so that
the same move at another place, a little longer or shorter, or in the other direction along the same axes (a
lift and a put-down, the way to the mouth and back) has nearly the same description; what does not get somewhere
(a few millimetres of settling as the fingers let go) is taken off first. A hold is all zeros.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from learning.demonstrations import Demonstration, StillRule

DESCRIPTOR_NAMES = ("travel_x", "travel_y", "travel_z", "turn_x", "turn_y", "turn_z", "fingers")
# How strokes are cut and described, stored with a library learned from them (a library grows only with the same);
# raised whenever the cutting or the description changes.
STROKES_VERSION = 2


@dataclass(frozen=True)
class StrokeRule:
    still: StillRule = field(default_factory=StillRule)
    window_s: float = 0.2           # the speeds `still` is applied to are measured over this window
    min_span_m: float = 0.01        # a move spans at least this (the diagonal of its positions' bounding box) ...
    min_turn_rad: float = 0.05      # ... or turns at least this from its first sample ...
    min_fingers: float = 0.05       # ... or changes the fingers by at least this
    hold_s: float = 1.0             # a rest at least this long between two moves is a hold
    # a move whose hand slows to under this share of its peak speeds before and after is two moves (one speed
    # peak per move); the hand's speed counts its turning as that of a point `turn_radius_m` away
    dip_fraction: float = 0.1
    corner_fraction: float = 0.7
    corner_speed_m_s: float = 0.02
    corner_rad: float = 0.5
    corner_window_s: float = 0.3   # the path's way in and out of a corner: over this before and after it, ...
    corner_min_m: float = 0.003    # ... each at least this long (a sensor's noise at a rest turns every way)
    turn_radius_m: float = 0.1
    travel_scale_m: float = 0.02    # the saturation scales of the description
    turn_scale_rad: float = 0.09
    fingers_scale: float = 0.05

    def __post_init__(self) -> None:
        for name in ("window_s", "min_span_m", "min_turn_rad", "min_fingers", "hold_s", "dip_fraction",
                     "corner_fraction", "corner_speed_m_s", "corner_rad", "corner_window_s", "corner_min_m",
                     "turn_radius_m", "travel_scale_m", "turn_scale_rad", "fingers_scale"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"stroke rule: {name} must be a positive number (got {value!r})")

    def to_dict(self) -> dict:
        return asdict(self)   # every field, the still rule's as its own dict


@dataclass(frozen=True)
class Stroke:
    start: int          # first sample
    end: int            # one past the last sample
    hold: bool          # a hold (the hand and fingers still) rather than a move


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of every run of True."""
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def _turn_angle(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """The rotation angle (rad) between unit quaternions, row by row (q and -q are one orientation)."""
    return 2.0 * np.arccos(np.clip(np.abs(np.sum(qa * qb, axis=-1)), 0.0, 1.0))


def _gets_somewhere(demo: Demonstration, a: int, b: int, rule: StrokeRule) -> bool:
    lo = max(a - 1, 0)   # from the rest before the run
    span = float(np.linalg.norm(np.ptp(demo.pose[lo:b, :3], axis=0)))
    q = demo.pose[lo:b, 3:7]
    turn = float(_turn_angle(q, q[0]).max())
    return span >= rule.min_span_m or turn >= rule.min_turn_rad or float(np.ptp(demo.fingers[lo:b])) >= rule.min_fingers


def _steps(demo: Demonstration) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N - 1,) three times: per step its duration (s), the hand's travel (m) and its turn (rad)."""
    q = demo.pose[:, 3:7]
    return np.diff(demo.t), np.linalg.norm(np.diff(demo.pose[:, :3], axis=0), axis=1), _turn_angle(q[1:], q[:-1])


def _per_sample(step: np.ndarray) -> np.ndarray:
    """Per-step values as per sample, the step to each sample (the first sample as its successor)."""
    return np.concatenate([step[:1], step])


def hand_speed(demo: Demonstration, rule: StrokeRule) -> np.ndarray:
    """(N,) per sample the hand's speed over the step to it (m/s; the first sample as its successor), its turning
    counted as the speed of a point `turn_radius_m` from the tool centre point."""
    if demo.n_samples < 2:
        return np.zeros(demo.n_samples)
    dt, travel, turn = _steps(demo)
    return _per_sample((travel + rule.turn_radius_m * turn) / dt)


def _corner_rad(positions: np.ndarray, k: int, a: int, b: int, reach: int, shortest_m: float) -> float:
    """How far the path turns at sample k: the angle between its way in (from `reach` samples before, within
    [a, b)) and its way out (to `reach` after); 0 where either is shorter than `shortest_m`."""
    way_in = positions[k] - positions[max(a, k - reach)]
    way_out = positions[min(b - 1, k + reach)] - positions[k]
    n_in, n_out = float(np.linalg.norm(way_in)), float(np.linalg.norm(way_out))
    if n_in < shortest_m or n_out < shortest_m:
        return 0.0
    return float(np.arccos(np.clip(np.dot(way_in, way_out) / (n_in * n_out), -1.0, 1.0)))


def _split_at_dips(speed: np.ndarray, a: int, b: int, rule: StrokeRule, positions: np.ndarray,
                   rate_hz: float) -> list[tuple[int, int]]:
    """[a, b) cut at every sample where the speed has a local minimum under `dip_fraction` of the highest speed on
    each side of it (within the run), or a slow corner (see the module docstring)."""
    cuts = []
    lo = a
    reach = max(1, int(round(rule.corner_window_s * rate_hz)))
    for k in range(a + 1, b - 1):
        if speed[k] <= speed[k - 1] and speed[k] < speed[k + 1]:
            before, after = float(speed[lo:k].max()), float(speed[k + 1:b].max())
            slowest = min(before, after)
            if slowest < rule.still.speed_m_s:   # not between two moves of the hand (the fingers move alone)
                continue
            corner = (speed[k] < rule.corner_fraction * slowest and speed[k] < rule.corner_speed_m_s
                      and _corner_rad(positions, k, a, b, reach, rule.corner_min_m) >= rule.corner_rad)
            if speed[k] < rule.dip_fraction * slowest or corner:
                cuts.append(k)
                lo = k
    edges = [a] + cuts + [b]
    return list(zip(edges[:-1], edges[1:]))


def moving_parts(demo: Demonstration, rule: StrokeRule) -> tuple[np.ndarray, np.ndarray]:
    """(N,) bool twice: the samples around which the hand moves or turns, and those around which the fingers
    change, at least as fast as `rule.still` says, measured from `window_s` / 2 before the sample to `window_s` / 2
    after it (the ends clipped), so that sensor noise sample to sample does not read as motion."""
    n = demo.n_samples
    if n < 2:
        return np.ones(n, dtype=bool), np.ones(n, dtype=bool)
    dt = float(np.median(np.diff(demo.t)))
    k = max(1, int(round(rule.window_s / 2 / dt)))
    lo, hi = np.maximum(np.arange(n) - k, 0), np.minimum(np.arange(n) + k, n - 1)
    span = demo.t[hi] - demo.t[lo]
    speed = np.linalg.norm(demo.pose[hi, :3] - demo.pose[lo, :3], axis=1) / span
    turn = _turn_angle(demo.pose[hi, 3:7], demo.pose[lo, 3:7]) / span
    fingers = np.abs(demo.fingers[hi] - demo.fingers[lo]) / span
    still = rule.still
    return (speed >= still.speed_m_s) | (turn >= still.turn_rad_s), fingers >= still.fingers_1_s


def _step_rates(demo: Demonstration, rule: StrokeRule) -> tuple[np.ndarray, np.ndarray]:
    """(N,) twice: per sample how fast the hand and the fingers moved over the step to it, in units of
    `rule.still` (the hand's the larger of its speed and its turning; the first sample as its successor)."""
    if demo.n_samples < 2:
        return np.zeros(demo.n_samples), np.zeros(demo.n_samples)
    dt, travel, turn = _steps(demo)
    still = rule.still
    hand = np.maximum(travel / (dt * still.speed_m_s), turn / (dt * still.turn_rad_s))
    return _per_sample(hand), _per_sample(np.abs(np.diff(demo.fingers)) / (dt * still.fingers_1_s))


def _split_where_parts_change(demo: Demonstration, a: int, b: int, hand: np.ndarray, fingers: np.ndarray,
                              rates: tuple[np.ndarray, np.ndarray], rule: StrokeRule) -> list[tuple[int, int]]:
    """[a, b) cut where what moves changes: between a sample where only the hand moves and a later one where only
    the fingers do (or the other way round), at the first sample whose step moves the part that takes over more
    than the other (`rates`: `_step_rates`), provided the pieces on both sides get somewhere (the hand arriving
    at the bottle runs on into closing the fingers)."""
    alone = np.where(hand[a:b] & ~fingers[a:b], 1, np.where(fingers[a:b] & ~hand[a:b], 2, 0))
    at = np.flatnonzero(alone) + a                 # the samples where one part moves alone, and which part
    kinds = alone[at - a]
    hand_rate, fingers_rate = rates
    changes = np.flatnonzero(kinds[1:] != kinds[:-1])
    candidates = []
    for m, c in enumerate(changes):
        # from the last sample the old part moved alone to the last the new one does before the next change
        i, j = int(at[c]), int(at[changes[m + 1]]) if m + 1 < len(changes) else b - 1
        new, old = (fingers_rate, hand_rate) if kinds[c + 1] == 2 else (hand_rate, fingers_rate)
        ahead = new[i + 1:j + 1] > old[i + 1:j + 1]
        candidates.append(i + 1 + int(np.argmax(ahead)) if ahead.any() else int(at[c + 1]))
    cuts, lo = [], a
    for m, cut in enumerate(candidates):
        nxt = candidates[m + 1] if m + 1 < len(candidates) else b
        if _gets_somewhere(demo, lo, cut, rule) and _gets_somewhere(demo, cut, nxt, rule):
            cuts.append(cut)
            lo = cut
    edges = [a] + cuts + [b]
    return list(zip(edges[:-1], edges[1:]))


def _onset(rate: np.ndarray, a: int, rest_start: int, end: int, reach: int) -> int:
    """The first sample of a move [a, end) that follows a rest [rest_start, a): the first whose step moves clearly
    above the rest's own noise (3 times its median step rate, and at least a tenth of the still rule), looked for
    within `reach` samples of `a` (the windowed rule starts a move up to that early, and a slow start that late)."""
    floor = max(3.0 * float(np.median(rate[rest_start:a])), 0.1)
    if rate[a] <= floor:
        later = np.flatnonzero(rate[a + 1:min(a + reach, end - 1) + 1] > floor)
        return a + 1 + int(later[0]) if later.size else a
    first = a
    while first - 1 > rest_start and first > a - reach and rate[first - 1] > floor:
        first -= 1
    return first


def strokes_of(demo: Demonstration, rule: StrokeRule, rate_hz: float) -> list[Stroke]:
    """The demonstration's strokes in order, tiling samples 0 .. N (see the module docstring); `rate_hz` is the
    demonstration's sample rate (it has been resampled to it). A demonstration without a move is one hold."""
    n = demo.n_samples
    hand, fingers = moving_parts(demo, rule)
    speed = hand_speed(demo, rule)
    rates = _step_rates(demo, rule)
    moves = [(e, f) for a, b in _runs(hand | fingers)
             for c, d in _split_where_parts_change(demo, a, b, hand, fingers, rates, rule)
             for e, f in _split_at_dips(speed, c, d, rule, demo.pose[:, :3], rate_hz)
             if _gets_somewhere(demo, e, f, rule)]
    if not moves:
        return [Stroke(0, n, True)]
    rate = np.maximum(*rates)
    reach = max(1, int(round(rule.window_s / 2 * rate_hz)))
    moves = moves[:1] + [(_onset(rate, a, p, b, reach) if a > p else a, b)
                         for (_, p), (a, b) in zip(moves, moves[1:])]
    strokes: list[Stroke] = []
    hold_samples = rule.hold_s * rate_hz
    for k, (a, b) in enumerate(moves):
        start = 0 if k == 0 else a
        if strokes and strokes[-1].end < start:   # strokes[-1] is the move before (a hold is followed by a move)
            prev = strokes[-1]
            if start - prev.end >= hold_samples:
                strokes.append(Stroke(prev.end, start, True))
            else:   # a pause: the end of the move before it
                strokes[-1] = Stroke(prev.start, start, False)
        strokes.append(Stroke(start, b, False))
    last = strokes[-1]
    strokes[-1] = Stroke(last.start, n, last.hold)
    return strokes


def _saturated(v: np.ndarray, dead: float, scale: float) -> np.ndarray:
    """v's magnitude less `dead` (never below 0), as m / (m + scale), split over v's axes in proportion to |v|'s
    components."""
    v = np.atleast_1d(np.abs(np.asarray(v, dtype=float)))
    norm = float(np.linalg.norm(v))
    m = max(norm - dead, 0.0)
    return np.zeros_like(v) if m == 0.0 else v / norm * m / (m + scale)


def stroke_descriptors(demo: Demonstration, strokes: list[Stroke], rule: StrokeRule) -> np.ndarray:
    """(len(strokes), 7): per stroke, from the sample before it to its last sample, the hand's travel along x, y,
    z and its turn about x, y, z of the base frame (the rotation vector of q_end q_start^-1) and the fingers'
    change (DESCRIPTOR_NAMES), each saturating (`_saturated`) with what does not get somewhere taken off its
    magnitude (`min_span_m`, `min_turn_rad`, `min_fingers`): the hand settling by a few millimetres as the
    fingers let go is not a move of the hand."""
    out = np.zeros((len(strokes), len(DESCRIPTOR_NAMES)))
    for k, s in enumerate(strokes):
        if s.hold:
            continue
        a, b = max(s.start - 1, 0), s.end - 1     # from the rest before it
        travel = demo.pose[b, :3] - demo.pose[a, :3]
        turn = (Rotation.from_quat(demo.pose[b, 3:7]) * Rotation.from_quat(demo.pose[a, 3:7]).inv()).as_rotvec()
        out[k, 0:3] = _saturated(travel, rule.min_span_m, rule.travel_scale_m)
        out[k, 3:6] = _saturated(turn, rule.min_turn_rad, rule.turn_scale_rad)
        out[k, 6] = _saturated(demo.fingers[b] - demo.fingers[a], rule.min_fingers, rule.fingers_scale)[0]
    return out


def sample_labels(stroke_labels: np.ndarray, strokes: list[Stroke], n_samples: int) -> np.ndarray:
    """Per sample the label of the stroke it lies in."""
    stroke_labels = np.asarray(stroke_labels, dtype=np.int64)
    if stroke_labels.shape != (len(strokes),):
        raise ValueError(f"{stroke_labels.shape[0]} labels for {len(strokes)} strokes")
    out = np.empty(n_samples, dtype=np.int64)
    for lab, s in zip(stroke_labels, strokes):
        out[s.start:s.end] = lab
    return out


def stroke_labels(labels: np.ndarray, strokes: list[Stroke]) -> np.ndarray:
    """Per stroke the label of its first sample (a stored segmentation read back stroke by stroke)."""
    labels = np.asarray(labels, dtype=np.int64)
    return np.array([labels[s.start] for s in strokes], dtype=np.int64)
