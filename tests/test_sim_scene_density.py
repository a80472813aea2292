"""Object density around an open stretch: none within open_radius_m, linear thinning over a second radius.

A dense garden seen across the open field would anchor LiDAR registration there again; the
simulator therefore keeps an object at distance d from the open stretch with probability
clip((d - r) / r, 0, 1). Counted against the Poisson expectation of that closed form.
"""

import numpy as np
import pytest

from kiss_imu.config.sim import SceneParams
from kiss_imu.sim.scenes import build_scene
from kiss_imu.sim.terrain import Terrain

R_OPEN = 15.0
DENSITY = 4000.0  # bushes per ha: enough counts to tell a linear ramp from a flat thinning


def expected(a: float, b: float) -> float:
    """Expected bush count at distance a..b from one open point: density x integral of keep(d) 2 pi d."""
    def prim(d):  # antiderivative of keep(d) * 2 pi d, piecewise
        if d <= R_OPEN:
            return 0.0
        if d <= 2 * R_OPEN:
            return 2 * np.pi / R_OPEN * (d**3 / 3 - R_OPEN * d**2 / 2 - (R_OPEN**3 / 3 - R_OPEN**3 / 2))
        return prim(2 * R_OPEN) + np.pi * (d**2 - 4 * R_OPEN**2)
    return DENSITY / 1e4 * (prim(b) - prim(a))


def test_objects_cleared_then_thinned_linearly_around_the_open_stretch():
    rng = np.random.default_rng(5)
    params = SceneParams(kind="garden", trees_per_ha=0.0, bushes_per_ha=DENSITY, walls=0, kerbs=False,
                         margin_m=80.0, open_radius_m=R_OPEN)
    terrain = Terrain.random(rng, 0.0, 40.0, 0.0)
    path = np.column_stack([np.linspace(0, 100, 200), np.zeros(200)])
    centre = np.array([[50.0, 40.0]])  # 40 m off the path: its clearance never reaches the rings below
    scene = build_scene(params, terrain, path, centre, rng)
    d = np.linalg.norm(scene.features - centre, axis=1)
    assert not (d < R_OPEN).any()
    for a, b in [(R_OPEN, 1.5 * R_OPEN), (1.5 * R_OPEN, 2 * R_OPEN), (2 * R_OPEN, 2.5 * R_OPEN)]:
        n, mu = int(((d >= a) & (d < b)).sum()), expected(a, b)
        assert abs(n - mu) < 4 * np.sqrt(mu), (a, b, n, mu)
    # The ramp's outer half holds 4x the inner half's objects (closed form); a flat thinning
    # would give the annuli's area ratio, 1.4. Observed counts must side with the ramp.
    n_in = int(((d >= R_OPEN) & (d < 1.5 * R_OPEN)).sum())
    n_out = int(((d >= 1.5 * R_OPEN) & (d < 2 * R_OPEN)).sum())
    assert expected(1.5 * R_OPEN, 2 * R_OPEN) / expected(R_OPEN, 1.5 * R_OPEN) == pytest.approx(4.0)
    assert n_out / n_in > 2.5


def test_without_open_stretch_density_is_uniform():
    rng = np.random.default_rng(6)
    params = SceneParams(kind="garden", trees_per_ha=0.0, bushes_per_ha=DENSITY, walls=0, kerbs=False,
                         margin_m=40.0)
    terrain = Terrain.random(rng, 0.0, 40.0, 0.0)
    path = np.column_stack([np.linspace(0, 100, 200), np.zeros(200)])
    scene = build_scene(params, terrain, path, None, rng)
    # Bushes (radius 0.4-1.3 m) keep clearance_m + radius off the path: count those well away.
    away = np.abs(scene.features[:, 1]) > 5.0
    area_ha = (180.0 * (80.0 - 2 * 5.0)) / 1e4
    mu = DENSITY * area_ha
    assert abs(away.sum() - mu) < 4 * np.sqrt(mu), (away.sum(), mu)
