"""Continuous collision detection between straight-line motions within one step.

Over a step of length dt both bodies move in straight lines, so their gap is
``p + w t`` (p: relative position at the start, w: relative velocity); its smallest norm
over ``t in [0, dt]`` decides contact, not only the positions at the samples. A contact
*episode* is a maximal run of consecutive steps in which the pair is in contact; each new
episode counts one collision, except one already running at t = 0 (an initial overlap).

Separation is reported twice: ``min_ratio``, the smallest distance / sum of radii of any
pair at any time (an initial overlap included), and ``min_ratio_apart``, the same over
every pair *outside its initial-overlap episode* (the one rule that keeps a layout that
starts two agents overlapping from hiding the separation of all the others, and that
counts the pair itself again once it has separated).

Touching is not colliding: ORCA steers agents exactly tangent, and floating point then
puts the distance a few ulps either side of the sum of radii. A pair is in contact when
its distance falls below the sum of radii by more than ``CONTACT_TOL`` of it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ..neighbors import SpatialIndex, parallel_for
from ..obstacles import ShapeContacts
from ._kernels import (
    contact_reach,
    contact_totals,
    grid_contact_keys,
    grid_contacts,
    grid_contacts_parallel,
    max_norm,
    segment_gaps,
)

Array = NDArray[np.float64]

#: Relative shortfall of distance below the sum of radii that counts as contact.
CONTACT_TOL = 1e-9


def segment_gaps_of(p: Array, w: Array, dt: float) -> tuple[Array, Array, Array]:
    """Smallest |p + w t| for t in [0, dt] [m], the t where it occurs [s] and |p + w dt|
    [m], for relative positions p and velocities w of shape (..., d)."""
    shape = p.shape[:-1]
    P = np.ascontiguousarray(p, dtype=float).reshape(-1, p.shape[-1])
    W = np.ascontiguousarray(np.broadcast_to(w, p.shape), dtype=float).reshape(P.shape)
    m = P.shape[0]
    g, t, e = np.empty(m), np.empty(m), np.empty(m)
    segment_gaps(P, W, float(dt), g, t, e)
    return g.reshape(shape), t.reshape(shape), e.reshape(shape)


def segment_min_distance(p: Array, w: Array, dt: float) -> tuple[Array, Array]:
    """Smallest |p + w t| for t in [0, dt], and the t where it occurs (vectorised)."""
    g, t, _ = segment_gaps_of(p, w, dt)
    return g, t


def _new_keys(keys: NDArray[np.int64], before: NDArray[np.int64]) -> NDArray[np.int64]:
    """Keys not in ``before`` (both unique); the common empty cases without a sort."""
    if keys.size == 0 or before.size == 0:
        return keys
    return np.setdiff1d(keys, before, assume_unique=True)


#: The empty key set (never written to).
_NO_KEYS = np.zeros(0, dtype=np.int64)
_NO_KEYS.flags.writeable = False


def _join(parts: list[NDArray[np.int64]]) -> NDArray[np.int64]:
    if not parts:
        return np.zeros(0, dtype=np.int64)
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


class ContactTracker:
    """Counts collisions (new contact episodes) between agents and with static obstacles.

    Pair keys: agent-agent ``i * n + j`` (i < j); agent-obstacle ``n * n + i * O + k``.
    """

    def __init__(
        self, radii: Array, obstacles: Array, obstacle_radii: Array, shapes: Any = None
    ) -> None:
        self.radii = np.asarray(radii, dtype=float)
        # Polygons / polytopes / ground (solver/obstacles.py): keys after the circles'.
        self.shapes = ShapeContacts(shapes) if shapes is not None else None
        self.n = self.radii.shape[0]
        self.obstacles = np.asarray(obstacles, dtype=float)
        self.obstacle_radii = np.asarray(obstacle_radii, dtype=float)
        self.obs_tree = cKDTree(self.obstacles) if len(self.obstacles) else None
        self._rmax = float(self.radii.max()) if self.n else 0.0
        self.in_contact = np.zeros(0, dtype=np.int64)
        self.collisions = 0
        self.obstacle_collisions = 0
        self.initial_overlaps = 0
        self.min_ratio = np.inf
        self.min_ratio_apart = np.inf  # every pair outside its initial-overlap episode
        self.last_ratio = np.inf
        self._initial_running = np.zeros(0, dtype=np.int64)  # initial episodes not over
        self._best_other = np.inf  # obstacles and shapes, of the last _contacts call
        self.first_collision_time: float | None = None
        self.initial_keys = np.zeros(0, dtype=np.int64)
        self.episodes: dict[int, int] = {}  # pair key -> collisions
        # Contacts seen only at the sampled positions (end of each step), as a simulator
        # that does not check between samples would count them.
        self.sampled_collisions = 0
        self._sampled_contact = np.zeros(0, dtype=np.int64)

    def start(self, pos: Array) -> None:
        """Record the contacts present at t = 0 (initial overlaps, not collisions)."""
        keys, best = self._contacts(pos, np.zeros_like(pos), 0.0)
        self.in_contact = keys
        self._sampled_contact = keys
        self.initial_keys = keys
        self._initial_running = keys
        self.initial_overlaps = int(keys.size)
        self._nearest_ratio(pos)
        self.min_ratio = min(self.min_ratio, best)
        if keys.size:
            zero = np.zeros_like(pos)
            self.min_ratio_apart = min(self.min_ratio_apart, self._ratio_apart(pos, zero, 0.0))
        else:
            self.min_ratio_apart = self.min_ratio

    def _nearest_ratio(self, pos: Array) -> None:
        if self.n >= 2:
            d, j = cKDTree(pos).query(pos, k=2)
            r = d[:, 1] / (self.radii + self.radii[j[:, 1]])
            self.min_ratio = min(self.min_ratio, float(r.min()))

    def _ratio_apart(self, pos: Array, vel: Array, dt: float) -> float:
        """Smallest gap ratio over the step of the agent pairs not in a running
        initial-overlap episode (those within contact reach, and each agent's nearest few),
        and of the obstacles and shapes unless one of those is (then they wait until it is
        over)."""
        n = self.n
        best = np.inf
        running = self._initial_running
        if not np.any(running >= n * n):
            best = self._best_other
        if n >= 2:
            reach = contact_reach(self._rmax, max_norm(vel), dt)
            tree = cKDTree(pos)
            near = tree.query_pairs(reach, output_type="ndarray").astype(np.int64)
            _, nn = tree.query(pos, k=min(n, 13))
            own = np.repeat(np.arange(n), nn.shape[1] - 1)
            other = nn[:, 1:].ravel().astype(np.int64)
            ok = other < n
            knn = np.stack([np.minimum(own, other), np.maximum(own, other)], axis=1)[ok]
            pairs = np.unique(np.concatenate([near.reshape(-1, 2), knn]), axis=0)
            pairs = pairs[pairs[:, 0] != pairs[:, 1]]
            i, j = pairs[:, 0], pairs[:, 1]
            g, _, _ = segment_gaps_of(pos[j] - pos[i], vel[j] - vel[i], dt)
            ratio = g / (self.radii[i] + self.radii[j])
            keep = ~np.isin(i * n + j, running)
            if np.any(keep):
                best = min(best, float(ratio[keep].min()))
        return best

    def _agent_contacts(
        self, pos: Array, vel: Array, dt: float, reach: float, index: SpatialIndex | None,
        scanned: tuple[int, int, float] | None = None,
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], float]:  # fmt: skip
        """Agent pairs within ``reach`` [m]: keys in contact during the step, keys in
        contact at its end, smallest gap ratio. The step's grid when it can answer, else
        a kd-tree's pairs; the same pair test either way. ``scanned``: the grid scan's
        totals (:func:`~solver.sim._kernels.contact_totals` of this motion and reach),
        already computed by the compiled step."""
        n = self.n
        index = SpatialIndex(pos, reach) if index is None else index
        if index.covers(reach):
            args = (pos, vel, self.radii, dt, CONTACT_TOL, *index.grid_args(), reach)
            if scanned is None:
                best = np.empty(n)
                counts = np.empty((n, 2), dtype=np.int64)
                scan = grid_contacts_parallel if parallel_for(n) else grid_contacts
                scan(*args, best, counts)
                scanned = contact_totals(best, counts)
            hits, ends, smallest = scanned
            if not (hits or ends):  # the common case: no pair within contact distance
                return _NO_KEYS, _NO_KEYS, smallest
            keys = np.empty(hits, dtype=np.int64)
            at_end = np.empty(ends, dtype=np.int64)
            grid_contact_keys(*args, keys, at_end)
            return np.sort(keys), np.sort(at_end), smallest
        pairs = index.tree.query_pairs(reach, output_type="ndarray").astype(np.int64)
        i, j = pairs[:, 0], pairs[:, 1]
        g, _, e = segment_gaps_of(pos[j] - pos[i], vel[j] - vel[i], dt)
        rsum = self.radii[i] + self.radii[j]
        ratio = g / rsum
        hit = ratio < 1.0 - CONTACT_TOL
        end = e < rsum * (1.0 - CONTACT_TOL)
        return (
            np.sort(i[hit] * n + j[hit]),
            np.sort(i[end] * n + j[end]),
            float(ratio.min()) if ratio.size else np.inf,
        )

    def _contacts(
        self, pos: Array, vel: Array, dt: float, index: SpatialIndex | None = None,
        scanned: tuple[int, int, float] | None = None,
    ) -> tuple[NDArray[np.int64], float]:  # fmt: skip
        """Keys of pairs in contact during [0, dt] and the smallest distance ratio of the
        close pairs (also records, in ``self._sampled``, the keys in contact at t = dt).
        ``scanned``: as :meth:`_agent_contacts`'."""
        n = self.n
        keys: list[NDArray[np.int64]] = []
        sampled: list[NDArray[np.int64]] = []
        best = np.inf
        self._best_other = np.inf
        if n == 0:
            self._sampled = _join([])
            return _join([]), best
        rmax = self._rmax
        vmax = -1.0  # the fastest speed, taken when needed
        if n >= 2:
            if scanned is not None and not (scanned[0] or scanned[1]):
                # The compiled step's scan found no pair within contact distance.
                k, s, best = _NO_KEYS, _NO_KEYS, scanned[2]
            else:
                # Any pair that can touch during the step starts within this distance.
                vmax = max_norm(vel)
                reach = contact_reach(rmax, vmax, dt)
                k, s, best = self._agent_contacts(pos, vel, dt, reach, index, scanned)
            keys.append(k)
            sampled.append(s)
        if self.obs_tree is not None:
            vmax = max_norm(vel) if vmax < 0.0 else vmax
            reach = rmax + float(self.obstacle_radii.max()) + vmax * dt + 1e-9
            lists = self.obs_tree.query_ball_point(pos, reach)
            ai = np.repeat(np.arange(n), [len(x) for x in lists])
            if ai.size:
                ok = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists if len(x)])
                g, _, e = segment_gaps_of(self.obstacles[ok] - pos[ai], -vel[ai], dt)
                rsum = self.radii[ai] + self.obstacle_radii[ok]
                ratio = g / rsum
                best = min(best, float(ratio.min()))
                self._best_other = min(self._best_other, float(ratio.min()))
                hit = ratio < 1.0 - CONTACT_TOL
                keys.append(np.sort(n * n + ai[hit] * len(self.obstacles) + ok[hit]))
                at_end = e < rsum * (1.0 - CONTACT_TOL)
                sampled.append(np.sort(n * n + ai[at_end] * len(self.obstacles) + ok[at_end]))
        if self.shapes is not None:
            # Polygons / polytopes / ground (solver/obstacles.py): keys after the circles'.
            ai, si, ratio, end = self.shapes.ratios(pos, vel, dt, self.radii)
            base = n * n + n * len(self.obstacles)
            if ratio.size:
                best = min(best, float(ratio.min()))
                self._best_other = min(self._best_other, float(ratio.min()))
            hit = ratio < 1.0 - CONTACT_TOL
            keys.append(np.unique(base + ai[hit] * self.shapes.n_keys + si[hit]))
            at_end = end < 1.0 - CONTACT_TOL
            sampled.append(np.unique(base + ai[at_end] * self.shapes.n_keys + si[at_end]))
        # Agent keys (< n * n) come before obstacle keys, circles before shapes: the
        # concatenation stays sorted.
        self._sampled = _join(sampled)
        return _join(keys), best

    def step(
        self,
        pos: Array,
        vel: Array,
        dt: float,
        t0: float,
        nearest: float = np.inf,
        index: SpatialIndex | None = None,
        scanned: tuple[int, int, float] | None = None,
    ) -> int:
        """Check the straight motion pos -> pos + vel dt; returns new collisions.

        ``nearest``: the smallest distance / sum of radii among nearest neighbours at the
        start of the step (known to the caller from its neighbour search); pairs that can
        touch within the step are checked continuously. ``index``: the step's
        :class:`~solver.neighbors.SpatialIndex` of ``pos`` (reused, not rebuilt);
        ``scanned``: its grid scan of this motion, already done (the compiled step's,
        which hands over no index when the scan found no pair in contact).
        """
        keys, best = self._contacts(pos, vel, dt, index, scanned)
        self.last_ratio = min(nearest, best)
        self.min_ratio = min(self.min_ratio, self.last_ratio)
        if self._initial_running.size:
            # An initial episode runs while the pair stays in contact, step after step.
            self._initial_running = np.intersect1d(self._initial_running, keys,
                                                   assume_unique=True)  # fmt: skip
        running = self._initial_running.size > 0
        apart = self._ratio_apart(pos, vel, dt) if running else self.last_ratio
        self.min_ratio_apart = min(self.min_ratio_apart, apart)
        new = _new_keys(keys, self.in_contact)
        self.in_contact = keys
        self.sampled_collisions += int(_new_keys(self._sampled, self._sampled_contact).size)
        self._sampled_contact = self._sampled
        if new.size:
            for k in new.tolist():
                self.episodes[k] = self.episodes.get(k, 0) + 1
            obstacle = int(np.count_nonzero(new >= self.n * self.n))
            self.obstacle_collisions += obstacle
            self.collisions += int(new.size)
            if self.first_collision_time is None:
                self.first_collision_time = t0
        return int(new.size)

    @property
    def quiet(self) -> bool:
        """Whether a step without pairs in contact needs nothing but its two ratios
        (:meth:`quiet_steps`): no initial overlap episode is running, and neither circles
        nor shapes are tracked."""
        return not self._initial_running.size and self.obs_tree is None and self.shapes is None

    def quiet_steps(self, nearest: Array, smallest: Array) -> list[float]:
        """:meth:`step` of each of a run of steps whose contact scans (the compiled step's)
        found no pair in contact, from each step's nearest-neighbour ratio and the scan's
        smallest gap ratio (``quiet`` must hold); returns each step's ``last_ratio``. The
        same state as :meth:`step` step by step: nothing is in contact after them."""
        ratios = []
        low, apart = self.min_ratio, self.min_ratio_apart
        for near, best in zip(nearest.tolist(), smallest.tolist(), strict=True):
            last = min(near, best)
            low = min(low, last)
            apart = min(apart, last)
            ratios.append(last)
        if ratios:
            self.last_ratio = ratios[-1]
            self.min_ratio, self.min_ratio_apart = low, apart
            self.in_contact = self._sampled = self._sampled_contact = _NO_KEYS
            self._best_other = np.inf
        return ratios

    def worst_pairs(self, ids: tuple[str, ...] = (), top: int = 5) -> list[dict[str, object]]:
        """The pairs with the most collisions: ids, count, and whether they started overlapping."""
        n = self.n
        name = (lambda i: ids[i]) if len(ids) == n else str  # noqa: E731
        out: list[dict[str, object]] = []
        for key, count in sorted(self.episodes.items(), key=lambda kv: -kv[1])[:top]:
            if key < n * n:
                pair = [name(key // n), name(key % n)]
            elif key >= n * n + n * len(self.obstacles) and self.shapes is not None:
                rest = key - n * n - n * len(self.obstacles)
                k = self.shapes.n_keys
                pair = [name(rest // k), f"shape:{rest % k}"]
            else:
                rest = key - n * n
                pair = [name(rest // len(self.obstacles)), f"obstacle:{rest % len(self.obstacles)}"]
            out.append(
                {
                    "pair": pair,
                    "collisions": count,
                    "initially_overlapping": bool(np.isin(key, self.initial_keys)),
                }
            )
        return out
