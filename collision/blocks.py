"""Distance bounds for every checked pair at every sample, and exact values on demand.

The checker asks two questions of a batch of configurations: where is the
first sample closer than the margin, and what is the smallest distance.
Neither needs every distance exactly. Each kind of pair therefore yields a
:class:`Block` of (sample, pair) entries with a cheap numpy lower bound and
upper bound, and an ``exact`` function that the checker calls only for the
entries the bounds cannot decide (:func:`resolve`). Lower bounds come from
enclosing shapes (a cylinder lies in the capsule around its axis, a totem
and the table lie below their top planes); upper bounds are the distance of
one point of the segment. Exact values are closed forms or the
golden-section search of :mod:`collision.distance`, except for the
carried totem tilted against a standing totem, or hanging off the table's
edge: there FCL and surface points give upper bounds, and the value is
theirs where they meet the lower bound, the lower bound elsewhere
(conservative).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from collision.constants import BOUNDS_AGREE_M, CULL_CHUNK, VERTICAL_EPS
from collision.distance import (
    box_sdf,
    capsule_box,
    capsule_cylinder,
    cylinder_lowest_point,
    cylinder_sdf,
    cylinder_surface_points,
    segment_segment,
    vertical_cylinders,
)
from collision.geometry import TableBox

__all__ = ["Block", "Hit", "PairPlan", "Posed", "build_blocks", "resolve", "resolve_groups"]

Exact = Callable[[np.ndarray], np.ndarray]


@dataclass
class PairPlan:
    """The checked pairs of one world and allowed set, as index arrays.

    Attributes:
        names: (link, object) of each pair id.
        self_pairs: Arm body indices and pair ids, shape (P, 3).
        table_pairs: Arm body index and pair id, shape (P, 2).
        totem_pairs: Pair id per (arm body, standing totem), shape (nb, T),
            -1 where not checked.
        totem_names: Names of the standing totems, length T.
        totem_xy: Axis positions, shape (T, 2) [m].
        totem_z: Bottom and top heights, shape (T, 2) [m].
        totem_radius: Shape (T,) [m].
        carried_radius: Radius of the carried totem [m] (0 if none).
        carried_height: [m].
        carried_arm: Arm body index and pair id, shape (P, 2).
        carried_table: Pair id of (carried totem, table), -1 if none.
        carried_totems: Pair id per standing totem, shape (T,), -1 if none.
    """

    names: list[tuple[str, str]]
    self_pairs: np.ndarray
    table_pairs: np.ndarray
    totem_pairs: np.ndarray
    totem_names: list[str]
    totem_xy: np.ndarray
    totem_z: np.ndarray
    totem_radius: np.ndarray
    carried_radius: float = 0.0
    carried_height: float = 0.0
    carried_arm: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), int))
    carried_table: int = -1
    carried_totems: np.ndarray = field(default_factory=lambda: np.zeros(0, int))


@dataclass
class Posed:
    """The bodies of a batch of M configurations, in the base frame.

    Attributes:
        frames: Chain frames, shape (M, dof + 2, 4, 4).
        start: Arm body segment starts, shape (M, nb, 3) [m].
        end: Arm body segment ends, shape (M, nb, 3) [m].
        radius: Arm body radii, shape (nb,) [m].
        static: Bodies of the base plate (frame 0), shape (nb,) bool.
        carried_top: Carried totem top centre (the tool tip), shape (M, 3).
        carried_bottom: Its bottom centre, shape (M, 3) [m].
        fcl_distance: FCL distance of the carried totem to a named object
            at sample m, NaN when they overlap: ``(m, name) -> distance``.
    """

    frames: np.ndarray
    start: np.ndarray
    end: np.ndarray
    radius: np.ndarray
    static: np.ndarray
    carried_top: np.ndarray | None = None
    carried_bottom: np.ndarray | None = None
    fcl_distance: Callable[[int, str], float] | None = None


@dataclass(eq=False)
class Block:
    """Bounds of one kind of pair at some samples.

    Attributes:
        rows: Sample index of each entry, shape (K,).
        pairs: Pair id of each entry, shape (K,).
        lower: Lower bounds of the signed distances, shape (K,) [m].
        upper: Upper bounds, shape (K,) [m] (inf when unknown); equal to
            ``lower`` where the bound is already exact.
        exact: Exact distances of the entries at the given positions.
    """

    rows: np.ndarray
    pairs: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    exact: Exact


def _dense(pairs: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    rows = np.repeat(np.arange(m), len(pairs))
    return rows, np.tile(pairs, m)


def _self_block(posed: Posed, plan: PairPlan) -> Block:
    i, j, ids = plan.self_pairs.T
    s, e, r = posed.start, posed.end, posed.radius
    d, _, _ = segment_segment(s[:, i], e[:, i], s[:, j], e[:, j])
    d = (d - r[i] - r[j]).ravel()
    rows, pairs = _dense(ids, len(s))
    return Block(rows, pairs, d, d, lambda pos: d[pos])


def _table_block(posed: Posed, plan: PairPlan, table: TableBox) -> Block:
    b, ids = plan.table_pairs.T
    a, e = posed.start[:, b].reshape(-1, 3), posed.end[:, b].reshape(-1, 3)
    r = np.tile(posed.radius[b], len(posed.start))
    low = np.where((a[:, 2] <= e[:, 2])[:, None], a, e)
    # Distance to the table plane's lower half-space: exact when the lowest
    # point of the capsule is over the table (the box point below it is
    # the closest one), a lower bound otherwise.
    lower = low[:, 2] - r - table.z_top_m
    inside = np.all(np.abs(low[:, :2]) <= table.half_size_m, axis=1)
    upper = np.where(inside, lower, box_sdf(low - table.centre_m, table.half_extents_m) - r)

    def exact(pos: np.ndarray) -> np.ndarray:
        out = lower[pos].copy()
        off = ~inside[pos]
        if np.any(off):
            p = pos[off]
            out[off] = capsule_box(a[p], e[p], r[p], table.centre_m, table.half_extents_m)
        return out

    rows, pairs = _dense(ids, len(posed.start))
    return Block(rows, pairs, lower, upper, exact)


def _cull(
    lo: np.ndarray, hi: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray, reach: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sample, body, totem) triples whose boxes come within ``reach``.

    Boxes are swept over chunks of samples first, so that far totems cost
    one comparison per chunk, not per sample. The distance between two
    shapes is at least the gap between their boxes along any axis.

    Args:
        lo, hi: Body boxes, shape (M, nb, 3) [m].
        box_lo, box_hi: Totem boxes, shape (T, 3) [m].
        reach: [m].
    """
    m = len(lo)
    starts = np.arange(0, m, CULL_CHUNK)
    lo_c = np.minimum.reduceat(lo, starts, axis=0)
    hi_c = np.maximum.reduceat(hi, starts, axis=0)
    gap = np.maximum(
        box_lo[None, None] - hi_c[:, :, None], lo_c[:, :, None] - box_hi[None, None]
    ).max(axis=-1)
    c, b, t = np.nonzero(gap < reach)
    rows = (c[:, None] * CULL_CHUNK + np.arange(CULL_CHUNK)).ravel()
    b, t = np.repeat(b, CULL_CHUNK), np.repeat(t, CULL_CHUNK)
    keep = rows < m
    rows, b, t = rows[keep], b[keep], t[keep]
    if len(rows):
        # Second pass per sample: most chunk hits are near only part of the time.
        near = np.maximum(box_lo[t] - hi[rows, b], lo[rows, b] - box_hi[t]).max(axis=-1)
        keep = near < reach
        rows, b, t = rows[keep], b[keep], t[keep]
    return rows, b, t


def _totem_block(posed: Posed, plan: PairPlan, reach: float) -> Block:
    valid = plan.totem_pairs >= 0
    if not np.any(valid):
        return _empty()
    s, e, r = posed.start, posed.end, posed.radius
    lo = np.minimum(s, e) - r[:, None]
    hi = np.maximum(s, e) + r[:, None]
    tr = plan.totem_radius
    box_lo = np.column_stack([plan.totem_xy - tr[:, None], plan.totem_z[:, 0]])
    box_hi = np.column_stack([plan.totem_xy + tr[:, None], plan.totem_z[:, 1]])
    # Base-plate bodies never move: their entries at sample 0 stand for all
    # samples (a contact of theirs is a contact from the start).
    moving = np.nonzero(~posed.static)[0]
    rows, b, t = _cull(lo[:, moving], hi[:, moving], box_lo, box_hi, reach)
    b = moving[b]
    fixed_b, fixed_t = np.nonzero(valid & posed.static[:, None])
    rows = np.concatenate([rows, np.zeros(len(fixed_b), int)])
    b, t = np.concatenate([b, fixed_b]), np.concatenate([t, fixed_t])
    keep = valid[b, t]
    rows, b, t = rows[keep], b[keep], t[keep]
    a, z = s[rows, b], e[rows, b]
    rb, rt = r[b], tr[t]
    bottom = np.column_stack([plan.totem_xy[t], plan.totem_z[t, 0]])
    top = np.column_stack([plan.totem_xy[t], plan.totem_z[t, 1]])
    d_axis, u, _ = segment_segment(a, z, bottom, top)
    # The totem lies in the capsule around its axis, and below its top plane.
    lower = np.maximum(d_axis - rb - rt, np.minimum(a[:, 2], z[:, 2]) - rb - top[:, 2])
    centre = (bottom + top) / 2.0
    half = (top[:, 2] - bottom[:, 2]) / 2.0
    near_point = a + u[:, None] * (z - a)
    low_point = np.where((a[:, 2] <= z[:, 2])[:, None], a, z)
    upper = (
        np.minimum(
            cylinder_sdf(near_point - centre, rt, half), cylinder_sdf(low_point - centre, rt, half)
        )
        - rb
    )

    def exact(pos: np.ndarray) -> np.ndarray:
        value = capsule_cylinder(
            a[pos], z[pos], rb[pos], centre[pos], None, rt[pos], 2.0 * half[pos]
        )
        return np.minimum(value, upper[pos])

    return Block(rows, plan.totem_pairs[b, t], lower, upper, exact)


def _carried_arm_block(posed: Posed, plan: PairPlan) -> Block:
    assert posed.carried_top is not None and posed.carried_bottom is not None
    b, ids = plan.carried_arm.T
    m = len(posed.start)
    a, z = posed.start[:, b].reshape(-1, 3), posed.end[:, b].reshape(-1, 3)
    rb = np.tile(posed.radius[b], m)
    top = np.repeat(posed.carried_top, len(b), axis=0)
    bottom = np.repeat(posed.carried_bottom, len(b), axis=0)
    rotation = np.repeat(posed.frames[:, -1, :3, :3], len(b), axis=0)
    rc = np.full(len(a), plan.carried_radius)
    hc = np.full(len(a), plan.carried_height)
    d_axis, u, _ = segment_segment(a, z, top, bottom)
    lower = d_axis - rb - rc
    centre = (top + bottom) / 2.0
    near_local = np.einsum("kji,kj->ki", rotation, a + u[:, None] * (z - a) - centre)
    upper = cylinder_sdf(near_local, rc, hc / 2.0) - rb

    def exact(pos: np.ndarray) -> np.ndarray:
        value = capsule_cylinder(
            a[pos], z[pos], rb[pos], centre[pos], rotation[pos], rc[pos], hc[pos]
        )
        return np.minimum(value, upper[pos])

    rows, pairs = _dense(ids, m)
    return Block(rows, pairs, lower, upper, exact)


def _bounded_exact(
    posed: Posed,
    rows: np.ndarray,
    names: list[str],
    lower: np.ndarray,
    sampled_upper: Callable[[np.ndarray], np.ndarray],
) -> Exact:
    """Distances of the carried totem where no exact form exists here.

    Two upper bounds, FCL's GJK (it converges from above, but was measured
    up to 7 mm off for coaxial cylinders) and the least signed distance
    over points of the carried cylinder's surface, are compared with the
    proven lower bound: where they agree within ``BOUNDS_AGREE_M`` the upper
    bound is the answer, elsewhere the lower bound (conservative: a contact
    may be reported up to the gap early, never missed).
    """

    def exact(pos: np.ndarray) -> np.ndarray:
        assert posed.fcl_distance is not None
        gjk = np.array([posed.fcl_distance(int(rows[p]), names[p]) for p in pos])
        # NaN where FCL only says "in contact": the sampled bound then decides.
        upper = np.fmin(gjk, sampled_upper(pos))
        return np.where(upper - lower[pos] <= BOUNDS_AGREE_M, upper, lower[pos])

    return exact


def _carried_table_block(posed: Posed, plan: PairPlan, table: TableBox) -> Block:
    assert posed.carried_top is not None and posed.carried_bottom is not None
    m = len(posed.start)
    top, bottom, rc = posed.carried_top, posed.carried_bottom, plan.carried_radius
    low = cylinder_lowest_point(top, bottom, rc)
    # Exact where the lowest point is over the table (the box point below
    # it is the closest), the half-space bound elsewhere.
    lower = low[:, 2] - table.z_top_m
    inside = np.all(np.abs(low[:, :2]) <= table.half_size_m, axis=1)
    upper = np.where(inside, lower, np.inf)
    rows = np.arange(m)

    def sampled(pos: np.ndarray) -> np.ndarray:
        points = cylinder_surface_points(top[pos], bottom[pos], rc)
        return box_sdf(points - table.centre_m, table.half_extents_m).min(axis=1)

    bounded = _bounded_exact(posed, rows, ["table"] * m, lower, sampled)

    def exact(pos: np.ndarray) -> np.ndarray:
        out = lower[pos].copy()
        off = ~inside[pos]
        if np.any(off):
            out[off] = bounded(pos[off])
        return out

    return Block(rows, np.full(m, plan.carried_table), lower, upper, exact)


def _carried_totems_block(posed: Posed, plan: PairPlan) -> Block:
    assert posed.carried_top is not None and posed.carried_bottom is not None
    t_ids = np.nonzero(plan.carried_totems >= 0)[0]
    m = len(posed.start)
    rows, t = np.repeat(np.arange(m), len(t_ids)), np.tile(t_ids, m)
    top, bottom = posed.carried_top[rows], posed.carried_bottom[rows]
    rc, rt, h = plan.carried_radius, plan.totem_radius[t], plan.carried_height
    t_bottom = np.column_stack([plan.totem_xy[t], plan.totem_z[t, 0]])
    t_top = np.column_stack([plan.totem_xy[t], plan.totem_z[t, 1]])
    t_z = (t_bottom[:, 2], t_top[:, 2])
    # sin of the tilt from vertical, and the vertical extent of the cylinder.
    tilt = np.hypot(*(bottom - top)[:, :2].T) / max(h, 1e-12)
    vertical = tilt <= VERTICAL_EPS
    z_low = np.minimum(top[:, 2], bottom[:, 2]) - rc * tilt
    z_high = np.maximum(top[:, 2], bottom[:, 2]) + rc * tilt
    mid_xy = (top[:, :2] + bottom[:, :2]) / 2.0
    # A vertical carried totem: two parallel cylinders, closed form. A
    # tilted one lies inside the vertical cylinder of radius r + (h/2) sin
    # (tilt) around its midpoint, inside the capsule around its axis, and
    # above its lowest point: each gives a lower bound.
    enclosing = vertical_cylinders(
        mid_xy, (z_low, z_high), rc + 0.5 * h * tilt, plan.totem_xy[t], t_z, rt
    )
    d_axis, _, _ = segment_segment(top, bottom, t_bottom, t_top)
    lower = np.maximum.reduce([enclosing, d_axis - rc - rt, z_low - t_top[:, 2]])
    lower = np.where(vertical, enclosing, lower)
    upper = np.where(vertical, enclosing, np.inf)
    names = [plan.totem_names[k] for k in t]
    centre = (t_bottom + t_top) / 2.0
    half = (t_top[:, 2] - t_bottom[:, 2]) / 2.0

    def sampled(pos: np.ndarray) -> np.ndarray:
        points = cylinder_surface_points(top[pos], bottom[pos], rc)
        local = points - centre[pos, None]
        return cylinder_sdf(local, rt[pos, None], half[pos, None]).min(axis=1)

    bounded = _bounded_exact(posed, rows, names, lower, sampled)

    def exact(pos: np.ndarray) -> np.ndarray:
        out = lower[pos].copy()
        tilted = ~vertical[pos]
        if np.any(tilted):
            out[tilted] = bounded(pos[tilted])
        return out

    return Block(rows, plan.carried_totems[t], lower, upper, exact)


def _empty() -> Block:
    none = np.zeros(0, int)
    return Block(none, none, np.zeros(0), np.zeros(0), lambda pos: np.zeros(len(pos)))


def build_blocks(
    posed: Posed, plan: PairPlan, table: TableBox, margin: float | None, cull: bool = True
) -> list[Block]:
    """Bounds of every checked pair at every sample.

    Link-totem pairs are culled by bounding boxes at a reach no answer can
    depend on: the margin (no contact is left out) or the least upper bound
    of the other pairs, if larger (no candidate for the minimum is left
    out). With ``margin`` None and no other pairs nothing is culled.

    Args:
        posed: The bodies at M samples.
        plan: The checked pairs.
        table: The table.
        margin: The contact threshold of the query [m], if any.
        cull: False to keep every link-totem entry (for a full listing).

    Returns:
        The non-empty blocks.
    """
    blocks = []
    if len(plan.self_pairs):
        blocks.append(_self_block(posed, plan))
    if len(plan.table_pairs):
        blocks.append(_table_block(posed, plan, table))
    if posed.carried_top is not None:
        if len(plan.carried_arm):
            blocks.append(_carried_arm_block(posed, plan))
        if plan.carried_table >= 0:
            blocks.append(_carried_table_block(posed, plan, table))
        if np.any(plan.carried_totems >= 0):
            blocks.append(_carried_totems_block(posed, plan))
    blocks = [b for b in blocks if len(b.rows)]
    least_upper = min((float(b.upper.min()) for b in blocks), default=np.inf)
    reach = max(least_upper, -np.inf if margin is None else margin) if cull else np.inf
    blocks.append(_totem_block(posed, plan, reach))
    return [b for b in blocks if len(b.rows)]


@dataclass(frozen=True)
class Hit:
    """One (sample, pair) distance picked out by :func:`resolve`."""

    row: int
    pair: int
    distance_m: float


class _Entries:
    """All blocks' entries side by side, with exact values computed lazily."""

    def __init__(self, blocks: list[Block]) -> None:
        self.blocks = blocks
        self.rows = np.concatenate([b.rows for b in blocks] or [np.zeros(0, int)])
        self.pairs = np.concatenate([b.pairs for b in blocks] or [np.zeros(0, int)])
        self.lower = np.concatenate([b.lower for b in blocks] or [np.zeros(0)])
        self.upper = np.concatenate([b.upper for b in blocks] or [np.zeros(0)])
        # Bounds computed two ways can cross by rounding; keep them ordered.
        self.lower = np.minimum(self.lower, self.upper)
        self.block = np.concatenate(
            [np.full(len(b.rows), k) for k, b in enumerate(blocks)] or [np.zeros(0, int)]
        )
        self.pos = np.concatenate([np.arange(len(b.rows)) for b in blocks] or [np.zeros(0, int)])
        self.value = np.where(self.lower == self.upper, self.lower, np.nan)

    def exact(self, index: np.ndarray) -> np.ndarray:
        todo = index[np.isnan(self.value[index])]
        for k in np.unique(self.block[todo]):
            sel = todo[self.block[todo] == k]
            self.value[sel] = self.blocks[k].exact(self.pos[sel])
        return self.value[index]


def resolve(blocks: list[Block], margin: float | None) -> tuple[Hit | None, Hit | None]:
    """The first entry closer than ``margin`` and the smallest entry.

    Exact values are computed only where the bounds cannot decide: for the
    minimum, entries whose lower bound is below the least upper bound; for
    the first contact, entries whose bounds straddle the margin at samples
    up to the first proven contact.

    Returns:
        (first contact or None, minimum or None when there are no entries).
    """
    entries = _Entries(blocks)
    if len(entries.rows) == 0:
        return None, None
    minimum = _smallest(entries, np.arange(len(entries.rows)))
    return _first(entries, margin), minimum


def resolve_groups(blocks: list[Block], margin: float | None, group_of_pair: np.ndarray,
                   count: int) -> tuple[Hit | None, list[Hit | None]]:
    """The first entry closer than ``margin``, and the smallest entry of each
    of ``count`` groups of pairs (``group_of_pair``: a group number per pair
    index; None for a group with no entry), each exact as in :func:`resolve`."""
    entries = _Entries(blocks)
    groups = group_of_pair[entries.pairs] if len(entries.rows) else np.zeros(0, int)
    smallest = [_smallest(entries, np.nonzero(groups == g)[0]) for g in range(count)]
    return (_first(entries, margin) if len(entries.rows) else None), smallest


def _smallest(entries: _Entries, among: np.ndarray) -> Hit | None:
    """The smallest of the entries ``among``, exact."""
    if len(among) == 0:
        return None
    best_upper = float(np.min(entries.upper[among]))
    candidates = among[entries.lower[among] <= best_upper]
    values = entries.exact(candidates)
    k = candidates[int(np.argmin(values))]
    return Hit(int(entries.rows[k]), int(entries.pairs[k]), float(entries.value[k]))


def _first(entries: _Entries, margin: float | None) -> Hit | None:
    """The first entry (by row) closer than ``margin``, exact; None if none."""
    if margin is None:
        return None
    proven = entries.upper < margin
    last = int(entries.rows[proven].min()) if np.any(proven) else int(entries.rows.max())
    doubt = np.nonzero((entries.lower < margin) & ~proven & (entries.rows <= last))[0]
    if len(doubt):
        found = doubt[entries.exact(doubt) < margin]
        if len(found):
            last = min(last, int(entries.rows[found].min()))
        elif not np.any(proven):
            return None
    elif not np.any(proven):
        return None
    at_row = np.nonzero((entries.rows == last) & (entries.lower < margin))[0]
    values = entries.exact(at_row)
    k = at_row[int(np.argmin(values))]
    return Hit(last, int(entries.pairs[k]), float(entries.value[k]))
