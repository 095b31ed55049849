"""select_velocities with four square polygons and ~630 agents: median time of 30 calls
(the cost of the safe-horizon check of agents already touching a polygon)."""

import time

import numpy as np

from solver.obstacles import Polygon, Scene
from solver.select import select_velocities
from solver.types import Options

rng = np.random.default_rng(0)
n = 1000
P = rng.uniform(-60, 60, (n, 2))
V = rng.normal(size=(n, 2))


def sq(cx: float, cy: float) -> Polygon:
    return Polygon(((cx - 5, cy - 5), (cx + 5, cy - 5), (cx + 5, cy + 5), (cx - 5, cy + 5)), True)


scene = Scene([sq(-20, -20), sq(20, -20), sq(20, 20), sq(-20, 20)], 2)
P = P[np.all(np.abs(np.abs(P) - 20) > 6.5, axis=1)][:n]
m = len(P)
V = V[:m]
args = (P, V, V, [0.5] * m, [2.0] * m)
select_velocities(*args, options=Options(), shapes=scene)
ts = []
for _ in range(30):
    t = time.perf_counter()
    select_velocities(*args, options=Options(), shapes=scene)
    ts.append(time.perf_counter() - t)
print(m, "agents, median ms %.3f" % (1e3 * np.median(ts)))
