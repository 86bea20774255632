"""Cost-map layers: signs, zero where no hazard is, rendering, the cached static raster."""

import numpy as np
import pytest

from predictor.costmap import (
    CostParams,
    Grid,
    build_costmap,
    f_a,
    f_d,
    f_g,
    f_k,
    f_r,
    f_s,
    obstacle_sdf,
    render_layers,
    static_raster,
)
from predictor.interpreter import interpret
from sim.types import LightPhase
from tests.predictor.test_interpreter import W, history, straight_road

P = CostParams()


def _sample(cm, pts):
    """Bilinear values of every layer and field at world points (as the optimizer reads the fields)."""
    uv = cm.grid.to_cells(np.asarray(pts, float))
    c0, r0 = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    fu, fv = uv[:, 0] - c0, uv[:, 1] - r0
    out = {}
    for k, a in {**cm.layers, **cm.fields}.items():
        out[k] = ((1 - fu) * (1 - fv) * a[r0, c0] + fu * (1 - fv) * a[r0, c0 + 1] + (1 - fu) * fv * a[r0 + 1, c0]
                  + fu * fv * a[r0 + 1, c0 + 1])
    return out


def _costmap(m, x=50.0, v=10.0, phases=(), obstacles=(), others=None, y=-W / 2, **kw):
    h = history(x, y, v)
    it = interpret(m, h, None)
    return build_costmap(m, h[-1, :3], it.guess, it.reference, it.v_des, light_phases=phases,
                         obstacles=obstacles, others=others, **kw)


def test_cost_terms_zero_without_hazard_and_positive_with_it():
    assert f_g(np.array([P.tau_b + 0.1]), np.array([P.tau_b + 0.1]), P)[0] == 0.0
    assert f_g(np.array([0.5]), np.array([5.0]), P)[0] > 0 and f_g(np.array([-1.0]), np.array([5.0]), P)[0] > \
        f_g(np.array([0.5]), np.array([5.0]), P)[0]  # grows beyond the line (extended, pushes back)
    assert f_s(np.array([P.tau_s + 0.01]), P)[0] == 0.0 and f_s(np.array([-0.5]), P)[0] > 0
    assert f_d(np.array([P.tau_o + 0.01]), P)[0] == 0.0 and f_d(np.array([1.0]), P)[0] > 0
    assert f_r(np.array([P.tau_r + 0.1]), 10.0, P)[0] == 0.0 and f_r(np.array([1.0]), 0.0, P)[0] == 0.0
    assert f_r(np.array([1.0]), 10.0, P)[0] > f_r(np.array([1.0]), 5.0, P)[0] > 0  # velocity dependent
    assert f_r(np.array([-P.tau_pass - 0.1]), 10.0, P)[0] == 0.0
    assert f_k(np.array([P.kappa_max * 0.9]), P)[0] == 0.0 and f_k(np.array([-2 * P.kappa_max]), P)[0] > 0
    assert f_a(np.array([P.a_max * 0.9]), P)[0] == 0.0 and f_a(np.array([2 * P.a_max]), P)[0] > 0


def test_static_layer_signs_on_a_straight_road():
    cm = _costmap(straight_road())
    f = cm.fields
    raster = cm.layers["static"]
    assert np.all(raster[(f["d_solid"] > P.tau_b) & (f["d_broken"] > P.tau_b)] == 0.0)
    assert np.all(raster[f["d_solid"] < P.tau_b] > 0)
    centre = _sample(cm, [[60, -W / 2], [60, W / 2]])  # the optimizer interpolates the fields
    assert np.all(centre["d_solid"] > P.tau_b) and np.all(f_g(centre["d_solid"], centre["d_broken"], P) == 0.0)
    edge = _sample(cm, [[60, -W + 0.3], [60, -W - 2.0]])  # near and beyond the solid right edge
    assert edge["d_solid"][0] > 0 > edge["d_solid"][1]
    cost = f_g(edge["d_solid"], edge["d_broken"], P)
    assert 0 < cost[0] < cost[1]
    # the broken centre line costs a little, the solid edge much more at the same distance
    mid = _sample(cm, [[60, 0.0]])
    assert 0 < f_g(mid["d_solid"], mid["d_broken"], P)[0] < P.alpha_solid * P.tau_b**2


def test_solid_centre_line_of_a_two_way_road_counts_as_out():
    cm = _costmap(straight_road(two_way=True))
    s = _sample(cm, [[60, W / 2]])  # the oncoming lane
    assert s["d_solid"][0] < 0 and s["static"][0] > 0


def test_static_obstacle_distance_sign_and_layer():
    cone = np.array([[70.0, -2.0], [70.4, -2.0], [70.4, -1.6], [70.0, -1.6]])
    d = obstacle_sdf(np.array([[70.2, -1.8], [75.0, -1.8]]), [cone])
    assert d[0] < 0 < d[1] and d[1] == pytest.approx(4.6, abs=1e-9)
    cm = _costmap(straight_road(), obstacles=(cone,))  # 1.3 m cells: the cone is sub-cell, still repels
    s = _sample(cm, [[70.2, -1.8], [80.0, -1.8]])
    assert s["d_static"][0] < 1.0 and f_s(s["d_static"], P)[0] > 0 and f_s(s["d_static"], P)[1] == 0.0
    assert np.all(cm.layers["static"][cm.fields["d_static"] < P.tau_s] > 0)
    fine = _costmap(straight_road(), obstacles=(cone,), shape=(60, 200), resolution=0.25)
    s = _sample(fine, [[70.2, -1.8], [74.0, -1.8]])
    assert s["d_static"][0] < 0 < s["d_static"][1] and f_s(s["d_static"], P)[0] > P.alpha_static * P.tau_s**2


def test_moving_layer_zero_without_others_and_positive_near_them():
    assert np.all(_costmap(straight_road()).layers["moving"] == 0.0)
    lead = np.stack([65 + 5 * 0.1 * np.arange(1, 41), np.full(40, -W / 2)], axis=1)
    cm = _costmap(straight_road(), others={7: lead})
    assert cm.obstacles.shape == (1, 40, 2) and cm.obstacle_follow[0] == 1.0
    s = _sample(cm, [[66, -W / 2], [52, W / 2 + 1.5]])
    assert s["moving"][0] > 0 and s["moving"][1] == 0.0


def test_context_layer_red_vs_green():
    m = straight_road(red_at=70.0)
    green = _costmap(m, phases=(LightPhase.GREEN,))
    assert np.all(green.layers["context"] == 0.0) and len(green.stop_points) == 0
    red = _costmap(m, phases=(LightPhase.RED,))
    assert red.stop_ids == (0,)
    s = _sample(red, [[68.0, -W / 2], [50.0, -W / 2], [80.0, -W / 2], [68.0, W / 2]])
    assert s["context"][0] > 0  # just before the line
    assert s["context"][1] == 0.0 and s["context"][2] == 0.0  # beyond tau_r before it, well past it
    assert s["context"][3] == 0.0  # not on this lane
    # a line already behind the vehicle does not repel
    assert len(_costmap(m, x=75.0, phases=(LightPhase.RED,)).stop_points) == 0
    amber = _costmap(m, phases=(LightPhase.AMBER,))
    assert len(amber.stop_points) == 1  # amber repels too (CostParams.amber_is_red)


def test_nonholonomic_layer_zero_ahead_positive_beside():
    cm = _costmap(straight_road())
    s = _sample(cm, [[70, -W / 2], [52, -W / 2 + 4.0]])
    assert s["nonholonomic"][0] == 0.0 and s["nonholonomic"][1] > 0


def test_render_layers_gives_images_of_every_layer():
    cm = _costmap(straight_road(red_at=70.0), phases=(LightPhase.RED,))
    imgs = render_layers(cm)
    assert set(imgs) == {"static", "moving", "context", "nonholonomic", "d_solid", "d_broken", "d_static"}
    for name, img in imgs.items():
        assert img.dtype == np.uint8 and img.shape == (*cm.grid.shape, 3), name
    assert imgs["static"].std() > 0 and imgs["context"].std() > 0


def test_static_raster_is_built_once_per_map_and_window_covers_guess():
    m = straight_road()
    assert static_raster(m) is static_raster(m)
    cm = _costmap(m, v=14.0)
    uv = cm.grid.to_cells(np.array([[50.0, -W / 2], [50 + 14 * 4.0, -W / 2]]))
    assert np.all(uv >= 0) and np.all(uv[:, 0] <= cm.grid.shape[1] - 1) and np.all(uv[:, 1] <= cm.grid.shape[0] - 1)


def test_grid_round_trip_and_validation():
    g = Grid(origin=(3.0, -2.0), yaw=0.7, resolution=0.5, shape=(10, 12))
    c = g.cell_centers()
    uv = g.to_cells(c)
    assert np.allclose(uv[..., 0], np.arange(12)[None]) and np.allclose(uv[..., 1], np.arange(10)[:, None])
    with pytest.raises(ValueError, match="resolution"):
        Grid(origin=(0, 0), yaw=0, resolution=0.0, shape=(4, 4))
    with pytest.raises(ValueError, match="tau_b"):
        CostParams(tau_b=-1.0)
    with pytest.raises(ValueError, match="alpha_red"):
        CostParams(alpha_red=float("nan"))
