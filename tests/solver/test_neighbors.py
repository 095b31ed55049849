"""The step's spatial index: grid answers equal the kd-tree's, on any number of threads."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from solver.neighbors import SpatialIndex, find_neighbors, grid_knn, grid_knn_parallel
from solver.sim._kernels import grid_contacts, grid_contacts_parallel
from solver.sim.collisions import ContactTracker


def tree_neighbors(P, distance, J):
    """Reference: brute force, nearest first, ties by index, strictly within distance."""
    n = len(P)
    out = np.full((n, min(J, n - 1)), -1)
    for i in range(n):
        d = np.linalg.norm(P - P[i], axis=1)
        order = [j for j in np.lexsort((np.arange(n), d)) if j != i and d[j] < distance]
        out[i, : len(order[: out.shape[1]])] = order[: out.shape[1]]
    return out


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(16, 300),
    dim=st.sampled_from([2, 3]),
    spacing=st.floats(0.5, 20.0),
    distance=st.floats(1.0, 30.0),
    J=st.integers(1, 12),
    seed=st.integers(0, 2**31),
)
def test_grid_neighbours_equal_brute_force(n, dim, spacing, distance, J, seed):
    rng = np.random.default_rng(seed)
    P = rng.uniform(-1, 1, (n, dim)) * spacing * n ** (1 / dim) + rng.uniform(-1e4, 1e4, dim)
    index = SpatialIndex(P, distance)
    got = index.neighbors(distance, J)
    assert np.array_equal(got, tree_neighbors(P, distance, J))
    # The kd-tree path (no grid) gives the same (random floats: no ties).
    assert np.array_equal(got, find_neighbors(P, distance, J, tree=cKDTree(P)))


def test_equal_distances_are_ordered_by_index():
    g = np.stack(np.meshgrid(np.arange(10.0), np.arange(10.0)), -1).reshape(-1, 2)
    index = SpatialIndex(g, 1.5)
    assert index.grid
    idx = index.neighbors(1.5, 8)
    assert np.array_equal(idx, tree_neighbors(g, 1.5, 8))
    # Four at distance 1 by index, then the four diagonals by index.
    i = 55
    assert list(idx[i]) == [45, 54, 56, 65, 44, 46, 64, 66]


def test_crowded_cells_use_the_kd_tree_with_the_same_answer():
    rng = np.random.default_rng(1)
    P = rng.uniform(0, 10, (500, 2))  # all in one cell of 50 m
    index = SpatialIndex(P, 50.0)
    assert not index.grid
    assert np.array_equal(index.neighbors(50.0, 10), tree_neighbors(P, 50.0, 10))
    # Infinite distance (the reference tests): the kd-tree, every other agent.
    assert np.array_equal(SpatialIndex(P[:40], np.inf).neighbors(np.inf, 39),
                          tree_neighbors(P[:40], np.inf, 39))  # fmt: skip


@pytest.mark.parametrize("dim", [2, 3])
def test_a_crowd_below_the_occupancy_bound_stays_on_the_grid(dim):
    # About 40 agents per cell of 15 m (4 x 4 cells in 2D, 3 x 3 x 3 in 3D): crowded,
    # under GRID_MAX_OCCUPANCY, so the grid answers, with the brute force's answer.
    rng = np.random.default_rng(dim)
    cells = 16 if dim == 2 else 27
    P = rng.uniform(0, 60.0 if dim == 2 else 45.0, (40 * cells, dim))
    index = SpatialIndex(P, 15.0)
    assert index.grid
    assert np.array_equal(index.neighbors(15.0, 10), tree_neighbors(P, 15.0, 10))


def test_coincident_agents_are_neighbours_not_themselves():
    P = np.zeros((20, 3))
    idx = SpatialIndex(P, 1.0).neighbors(1.0, 5)
    assert not np.any(idx == np.arange(20)[:, None])
    assert np.all(idx >= 0)


@pytest.mark.parametrize("dim", [2, 3])
def test_parallel_kernels_give_the_one_thread_answer(dim):
    numba = pytest.importorskip("numba")
    rng = np.random.default_rng(dim)
    n = 3000
    P = rng.uniform(0, 5 * n ** (1 / dim), (n, dim))
    V = rng.normal(size=(n, dim)) * 3.0
    R = rng.uniform(0.3, 1.5, n)
    ix = SpatialIndex(P, 15.0)
    out = []
    for kernel in (grid_knn, grid_knn_parallel):
        idx, d2 = np.empty((n, 10), dtype=np.int64), np.empty((n, 10))
        kernel(P, *ix.grid_args(), 15.0, idx, d2)
        out.append((idx, d2))
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])
    res = []
    threads = numba.get_num_threads()
    for kernel in (grid_contacts, grid_contacts_parallel):
        best, counts = np.empty(n), np.empty((n, 2), dtype=np.int64)
        kernel(P, V, R, 0.5, 1e-9, *ix.grid_args(), 8.0, best, counts)
        res.append((best, counts))
    assert threads >= 1
    assert np.array_equal(res[0][0], res[1][0]) and np.array_equal(res[0][1], res[1][1])
    assert res[0][1].sum() > 0  # the scene has contacts: the comparison means something


@settings(max_examples=25, deadline=None)
@given(n=st.integers(16, 200), dim=st.sampled_from([2, 3]), speed=st.floats(0.0, 20.0),
       seed=st.integers(0, 2**31))  # fmt: skip
def test_grid_contacts_equal_the_kd_tree_path(n, dim, speed, seed):
    rng = np.random.default_rng(seed)
    P = rng.uniform(0, 2.0 * n ** (1 / dim), (n, dim))
    V = rng.normal(size=(n, dim)) * speed
    R = rng.uniform(0.2, 1.0, n)
    dt = 0.25
    grid, tree = (ContactTracker(R, np.zeros((0, dim)), np.zeros(0)) for _ in range(2))
    grid.start(P)
    tree.start(P)
    g_index = SpatialIndex(P, 15.0)
    t_index = SpatialIndex(P, np.inf)  # kd-tree pairs
    assert not t_index.grid
    a = grid.step(P, V, dt, 0.0, index=g_index)
    b = tree.step(P, V, dt, 0.0, index=t_index)
    assert a == b
    assert np.array_equal(grid.in_contact, tree.in_contact)
    assert np.array_equal(grid._sampled, tree._sampled)
    assert grid.last_ratio == pytest.approx(tree.last_ratio, rel=1e-12)


def test_cells_sharing_a_bucket_are_told_apart():
    # A table of two buckets: every bucket holds many cells; answers must not change.
    rng = np.random.default_rng(4)
    n = 400
    P = rng.uniform(0, 100, (n, 3))
    ix = SpatialIndex(P, 10.0)
    ix.mask = 1
    ix.start = np.empty(3, dtype=np.int64)
    from solver.neighbors import build_grid

    build_grid(ix.positions, 0.1, ix.mask, ix.coords, ix.order, ix.start, ix.spos, ix.scell)
    idx, d2 = np.empty((n, 6), dtype=np.int64), np.empty((n, 6))
    grid_knn(P, *ix.grid_args(), 10.0, idx, d2)
    assert np.array_equal(idx, tree_neighbors(P, 10.0, 6))


PARALLEL_RUN = r"""
import json
import numpy as np
from solver.sim.generators import sphere
from app.scenarios.format import to_spec
from solver.sim import simulate
from solver.neighbors import parallel_for
spec = to_spec(sphere(agents=300, radius=20.0, max_steps=60))
res = simulate(spec, record_frames=60)
print(json.dumps({"parallel": parallel_for(spec.n), "collisions": res.collisions,
                  "status": res.status_counts, "frames": res.trajectory.tolist(),
                  "trace": res.separation_trace.tolist()}))
"""


def test_a_run_on_two_threads_equals_the_one_thread_run():
    import json
    import os
    import subprocess
    import sys

    def run(threads):
        env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), SWARMVO_PARALLEL_MIN_AGENTS="0")
        p = subprocess.run([sys.executable, "-c", PARALLEL_RUN], capture_output=True, text=True,
                           env=env, timeout=600)  # fmt: skip
        assert p.returncode == 0, p.stderr
        return json.loads(p.stdout)

    one, two = run(1), run(2)
    assert not one["parallel"] and two["parallel"]
    assert one["frames"] == two["frames"] and one["trace"] == two["trace"]
    assert one["status"] == two["status"] and one["collisions"] == two["collisions"]


def test_the_grid_runs_as_plain_python_with_the_same_answers():
    import json
    import os
    import subprocess
    import sys

    code = (
        "import json, numpy as np\n"
        "from solver._jit import NUMBA_AVAILABLE\n"
        "from solver.neighbors import SpatialIndex\n"
        "P = np.random.default_rng(3).uniform(0, 60, (80, 3))\n"
        "ix = SpatialIndex(P, 12.0)\n"
        "print(json.dumps({'numba': NUMBA_AVAILABLE, 'grid': ix.grid,\n"
        "                  'idx': ix.neighbors(12.0, 6).tolist()}))\n"
    )
    env = dict(os.environ, SWARMVO_DISABLE_NUMBA="1")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["numba"] is False and out["grid"] is True
    P = np.random.default_rng(3).uniform(0, 60, (80, 3))
    assert np.array_equal(np.array(out["idx"]), tree_neighbors(P, 12.0, 6))
