"""The compiled whole-swarm selection (one call, block by block) against the general path
(the batch's arrays, then the chain), and against itself on any number of tasks."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from solver import _kernels as K
from solver.backends import registry
from solver.constraints import batch_args
from solver.neighbors import find_neighbors
from solver.select import _chain_options, run_chain, select_velocities, swarm_args, swarm_batch
from solver.types import Options


def _swarm(n: int, d: int, seed: int, obstacles: int = 0):
    rng = np.random.default_rng(seed)
    side = 4.0 * max(n, 1) ** (1.0 / d)  # crowded: many agents need a fallback
    P = rng.uniform(0.0, side, (n, d))
    V = rng.normal(0.0, 1.0, (n, d))
    VP = rng.normal(0.0, 1.5, (n, d))
    R = rng.uniform(0.3, 0.8, n)
    S = rng.uniform(1.0, 3.0, n)
    prio = rng.uniform(0.5, 2.0, n)
    coop = rng.random(n) > 0.1
    OP = rng.uniform(0.0, side, (obstacles, d))
    OR = rng.uniform(0.5, 2.0, obstacles)
    return P, V, VP, R, S, prio, coop, OP, OR


def NO_SHAPES(n: int, d: int) -> tuple[Any, ...]:
    """The block kernel's empty shape rows."""
    return np.zeros(n + 1, dtype=np.int64), np.empty((0, d + 1)), 0


OPTIONS = [
    Options(),
    Options(
        method="rvo",
        max_acceleration=3.0,
        time_step=0.2,
        fallback=("shorten", "grid", "relaxed", "brake"),
    ),
    Options(method="vo", safety_margin=0.05, max_neighbors=4, fallback=("relaxed",)),
    Options(solver="grid", max_vertical_speed=0.5, altitude_min=1.0, altitude_max=30.0),
]


@pytest.mark.parametrize("n", [1, 3, K.SELECT_BLOCK, K.SELECT_BLOCK + 1, 2 * K.SELECT_BLOCK + 37])
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("k", range(len(OPTIONS)))
def test_one_call_equals_the_general_path(n, d, k):
    opts = OPTIONS[k]
    if d == 2 and opts.max_vertical_speed is not None:
        opts = Options(solver="grid")
    P, V, VP, R, S, prio, coop, OP, OR = _swarm(n, d, seed=100 * n + 10 * d + k, obstacles=3)
    idx = find_neighbors(P, opts.neighbor_distance, opts.max_neighbors)
    fast = select_velocities(P, V, VP, R, S, priorities=prio, cooperative=coop, obstacles=OP,
                             obstacle_radii=OR, options=opts, neighbors=idx)  # fmt: skip
    backend = registry.resolve(opts.solver)
    batch = swarm_batch(P, V, VP, R, S, prio, coop, idx, OP, OR, opts)
    ref = run_chain(batch, opts, backend, force_grid=backend is None)
    assert fast.build_us == 0.0  # the one-call path answered
    np.testing.assert_array_equal(fast.velocities, ref.velocities)
    np.testing.assert_array_equal(fast.status, ref.status)
    np.testing.assert_array_equal(fast.fail_row, ref.fail_row)
    np.testing.assert_array_equal(fast.safe_horizon, ref.safe_horizon)
    if n > 20:
        assert len(set(fast.status.tolist())) > 1  # the scene exercises a fallback


@pytest.mark.parametrize("d", [2, 3])
def test_any_number_of_tasks_gives_the_same_answer(d):
    n = 5 * K.SELECT_BLOCK + 3
    opts = Options(max_acceleration=4.0)
    P, V, VP, R, S, prio, coop, OP, OR = _swarm(n, d, seed=7, obstacles=2)
    idx = find_neighbors(P, opts.neighbor_distance, opts.max_neighbors)
    args = batch_args(opts, **swarm_args(P, V, VP, R, S, prio, coop, idx, OP, OR, opts))
    outs = []
    for kernel, tasks, block in ((K.select_batch, 1, K.SELECT_BLOCK),
                                 (K.select_batch_parallel, 1, 16),
                                 (K.select_batch_parallel, 2, 33),
                                 (K.select_batch_parallel, 4, K.SELECT_BLOCK),
                                 (K.select_batch, 3, 7)):  # fmt: skip
        out = K.ChainOut(
            np.full((n, d), np.nan), np.full(n, -9), np.full(n, -9), np.full(n, np.nan)
        )
        kernel(*args, *NO_SHAPES(n, d), _chain_options(opts, d, False), out, tasks, block)
        outs.append(out)
    assert np.isfinite(outs[0].v).all() and (outs[0].status >= 0).all()
    for out in outs[1:]:
        for a, b in zip(outs[0], out, strict=True):
            np.testing.assert_array_equal(a, b)


def test_padding_after_the_last_neighbour_is_not_counted():
    # An agent with 2 neighbours among 10 slots has 2 rows; one with none has 0.
    P = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0], [500.0, 500.0]])
    V = np.zeros_like(P)
    opts = Options(max_neighbors=10)
    idx = find_neighbors(P, opts.neighbor_distance, opts.max_neighbors)
    batch = swarm_batch(P, V, V + 1.0, np.full(4, 0.5), np.full(4, 2.0), np.ones(4),
                        np.ones(4, dtype=bool), idx, np.zeros((0, 2)), np.zeros(0), opts)  # fmt: skip
    assert batch.normals.shape[1] == 3
    assert batch.count.tolist() == [2, 2, 2, 0]
    assert batch.vo_count.tolist() == [2, 2, 2, 0]


def test_parallel_twins_have_cache_files_of_their_own():
    # numba's disk cache names a kernel's file by its function's name and line, not by
    # its flags: a twin sharing the serial kernel's name would load the serial code.
    pytest.importorskip("numba")
    from solver.neighbors import grid_knn, grid_knn_parallel
    from solver.sim._kernels import grid_contacts, grid_contacts_parallel

    for serial, parallel in ((K.select_batch, K.select_batch_parallel),
                             (K.select_batch_polygons, K.select_batch_polygons_parallel),
                             (grid_knn, grid_knn_parallel),
                             (grid_contacts, grid_contacts_parallel)):  # fmt: skip
        assert parallel.targetoptions.get("parallel") and not serial.targetoptions.get("parallel")
        assert parallel._cache._cache_file._index_name != serial._cache._cache_file._index_name


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("k", [0, 1])
def test_one_call_with_shapes_equals_the_general_path(d, k):
    from solver.obstacles import Box, Ground, Polygon, Scene, add_scene_rows

    opts = OPTIONS[k]
    n = 2 * K.SELECT_BLOCK + 5
    P, V, VP, R, S, prio, coop, OP, OR = _swarm(n, d, seed=31 * d + k, obstacles=2)
    rng = np.random.default_rng(d + 10 * k)
    side = float(P.max())
    if d == 2:
        shapes = [Polygon(tuple((float(c[0] + dx), float(c[1] + dy))
                                for dx, dy in ((1, -1), (1, 1), (-1, 1), (-1, -1))))
                  for c in rng.uniform(0, side, (12, 2))]  # fmt: skip
        shapes.append(Polygon(((0.0, side / 2), (side, side / 2 + 1.0)), closed=False))
        # An agent inside a square and one on a wall: the touching check's cases.
        P[0] = np.array(shapes[0].vertices).mean(axis=0)
        P[1] = (side / 2, side / 2 + 0.5)
    else:
        shapes = [Box(center=tuple(map(float, c)), half_size=(1.0, 1.5, 2.0), yaw=0.3)
                  for c in rng.uniform(0, side, (8, 3))]  # fmt: skip
        shapes.append(Ground(height=float(P[:, 2].min() + 0.3)))
    scene = Scene(shapes, d)
    idx = find_neighbors(P, opts.neighbor_distance, opts.max_neighbors)
    fast = select_velocities(P, V, VP, R, S, priorities=prio, cooperative=coop, obstacles=OP,
                             obstacle_radii=OR, options=opts, neighbors=idx, shapes=scene)  # fmt: skip
    backend = registry.resolve(opts.solver)
    batch = swarm_batch(P, V, VP, R, S, prio, coop, idx, OP, OR, opts)
    batch = add_scene_rows(batch, P, V, R, S, scene, opts)
    assert batch.scene_rows[1] > batch.scene_rows[0]  # some agents have shapes' rows
    ref = run_chain(batch, opts, backend, force_grid=backend is None)
    assert fast.build_us == 0.0  # the one-call path answered
    np.testing.assert_array_equal(fast.velocities, ref.velocities)
    np.testing.assert_array_equal(fast.status, ref.status)
    np.testing.assert_array_equal(fast.safe_horizon, ref.safe_horizon)
    np.testing.assert_array_equal(fast.fail_row, ref.fail_row)


def test_the_fused_polygon_kernel_gives_one_answer_on_any_number_of_tasks():
    # Rows, blocks and the contact check in one call (select_batch_polygons): the answer of
    # the three steps one after the other (the rows, select_batch, shape_horizons), with
    # walls dense enough that the rows' regions overflow on several tasks.
    from solver.obstacles import Polygon, Scene, padded_radii, scene_rows
    from solver.select import _claim_limit, shape_horizons

    n, d = 3 * K.SELECT_BLOCK + 11, 2
    opts = Options()
    P, V, VP, R, S, prio, coop, OP, OR = _swarm(n, d, seed=5, obstacles=2)
    side = float(P.max())
    rng = np.random.default_rng(2)
    shapes = [Polygon(tuple((float(c[0] + dx), float(c[1] + dy))
                            for dx, dy in ((0.3, -0.3), (0.3, 0.3), (-0.3, 0.3), (-0.3, -0.3))))
              for c in rng.uniform(0, side, (400, 2))]  # fmt: skip
    shapes += [Polygon(((0.0, y), (side, y + 0.5)), closed=False) for y in np.linspace(0, side, 15)]
    scene = Scene(shapes, d)
    idx = find_neighbors(P, opts.neighbor_distance, opts.max_neighbors)
    args = batch_args(opts, **swarm_args(P, V, VP, R, S, prio, coop, idx, OP, OR, opts))
    chain = _chain_options(opts, d, False)

    def fresh():
        return K.ChainOut(np.full((n, d), np.nan), np.full(n, -9), np.full(n, -9),
                          np.full(n, np.nan))  # fmt: skip

    ref = fresh()
    x_start, x_rows, padded = scene_rows(scene, P, V, R, S, opts)
    counts = np.diff(x_start)

    def overflows(T: int) -> bool:  # a run has more rows than its region (4 per agent) holds
        cap = max(64, 4 * -(-n // T))
        return any(counts[t * n // T : (t + 1) * n // T].sum() > cap for t in range(T))

    assert overflows(2) and overflows(3) and overflows(4)
    K.select_batch(*args, x_start, x_rows, int(np.diff(x_start).max()), chain, ref, 1,
                   K.SELECT_BLOCK)  # fmt: skip
    shape_horizons(scene, P, padded, ref, opts)
    assert (ref.status == K.STATUS_RELAXED).any() and (ref.status == K.STATUS_OPTIMAL).any()
    assert scene.set2d is not None
    pad = padded_radii(opts, R, S, d)
    polygons = scene.set2d.fused_args(opts.obstacle_tau * S + pad, pad)
    assert polygons is not None
    for kernel, tasks, block in ((K.select_batch_polygons, 1, K.SELECT_BLOCK),
                                 (K.select_batch_polygons, 3, 7),
                                 (K.select_batch_polygons_parallel, 2, 33),
                                 (K.select_batch_polygons_parallel, 4, K.SELECT_BLOCK)):  # fmt: skip
        out = fresh()
        kernel(*args, polygons, pad, opts.time_horizon, _claim_limit(opts), chain, out, tasks,
               block)  # fmt: skip
        for a, b in zip(ref, out, strict=True):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("warm", "kernels"),
    [
        # A gateway with a geofence must not pay for compiling or loading the shapes'
        # kernels in its first control cycle.
        ("solver.select", "from solver import _obstacle_kernels as K\n"
                          "ks = (K.polygon_horizons, K.polygon_lines, K.polytope_rows)\n"),
        # Nor a run its first compiled step, in runs of steps or one step a call (with a
        # recorder).
        ("solver.sim.engine", "from solver.sim import _kernels as K\n"
                              "ks = (K.swarm_step, K.swarm_steps)\n"),
    ],
    ids=["shapes", "compiled-steps"],
)  # fmt: skip
def test_warmup_loads_the_kernels(warm, kernels):
    # In a fresh process: in this one, earlier tests may have loaded them.
    pytest.importorskip("numba")
    import subprocess
    import sys

    code = (
        kernels
        + f"from {warm} import warmup\nwarmup()\n"
        + ("for k in ks:\n    assert k.signatures, k\n")
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]


def test_the_kernel_cache_is_keyed_even_when_numba_was_imported_first(tmp_path):
    # A script that imports numba before swarmvo: the kernels still cache under the
    # directory keyed by every kernel file (solver._jit), not next to the sources.
    pytest.importorskip("numba")
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["SWARMVO_CACHE_DIR"] = str(tmp_path)
    code = (
        "import numba\n"
        "from solver import _jit\n"
        "assert numba.config.CACHE_DIR == _jit._cache_dir(), numba.config.CACHE_DIR\n"
        f"assert numba.config.CACHE_DIR.startswith({str(tmp_path)!r})\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
