"""Plane Poiseuille flow in a channel rotated against the grid (body-force driven, periodic box).

The channel of width W runs along (cos θ, sin θ) through a box with L_y = L_x tan θ, periodic in
x, y and z, so the channel and the solid slabs between its periodic images wrap exactly.  A body
force g along the channel drives it; the exact flow rate per unit depth is Q = g W³ / (12 ν).
"""

import numpy as np
import pytest
import trimesh

import cutcell_pic as cp

WIDTH, NU, G = 1.0, 1.0, 1.0


def rotated_channel(theta_deg: float, cells_across: int):
    theta = np.radians(theta_deg)
    solid = 0.5 * WIDTH  # slab between periodic images of the channel
    period = WIDTH + solid
    h = WIDTH / cells_across
    if theta_deg == 0:
        lx, ly = 4 * h, period
    else:
        ly = period / np.cos(theta)
        lx = ly / np.tan(theta)
    grid = cp.Grid((0.0, 0.0, -0.5 * h), (lx, ly, 0.5 * h), (max(1, round(lx / h)), round(ly / h), 1))
    along = np.array([np.cos(theta), np.sin(theta), 0.0])
    across = np.array([-np.sin(theta), np.cos(theta), 0.0])
    centre = np.array([lx / 2, ly / 2, 0.0])
    slabs = []
    for m in range(-2, 3):
        box = trimesh.creation.box(extents=(4 * (lx + ly), solid, 1.0))
        frame = np.eye(4)
        frame[:3, 0], frame[:3, 1], frame[:3, 3] = along, across, centre + across * (0.5 * period + m * period)
        box.apply_transform(frame)
        slabs.append(cp.surface_geometry(box.vertices, box.faces, fluid="outside", name=f"slab{m}"))
    return grid, cp.combine(*slabs), along


def channel_flow_rate(theta_deg, cells_across, steps=120, dt=0.5):
    grid, geom, along = rotated_channel(theta_deg, cells_across)
    cells = cp.cut_cells(grid, geom)
    solver = cp.GasSolver(cells, geom, cp.GasProperties(density=1.0, viscosity=NU), gravity=G * along,
                          periodic=("x", "y", "z"))
    state = solver.initial_state()
    for _ in range(steps):
        info = solver.step(state, dt)
        assert info["continuity_residual"] <= 1e-10
    depth = grid.spacing[2]
    return solver.flow_rate(state, 0, 0) / depth / (G * WIDTH ** 3 / (12 * NU))


@pytest.mark.parametrize("theta", [0.0, 22.5, 45.0])
def test_flow_rate_within_one_percent_at_16_cells_across(theta):
    assert abs(channel_flow_rate(theta, 16) - 1.0) < 0.01


def test_error_shrinks_at_second_order_and_the_angle_does_not_matter():
    errors = [abs(channel_flow_rate(22.5, n, steps=40 + 5 * n) - 1.0) for n in (8, 16)]
    order = np.log2(errors[0] / errors[1])
    assert order > 1.5, errors
    spread = abs(channel_flow_rate(10.0, 16) - channel_flow_rate(45.0, 16))
    assert spread < 0.01
