"""Images come out the right way up: a projected world point lands where it is drawn."""

from __future__ import annotations

import numpy as np
import pytest

import wcd.envs as E


def _marker_centroid(img: np.ndarray) -> tuple[float, float]:
    """(column, row) centroid of pure-magenta pixels."""
    px = img.astype(int)
    mask = (px[..., 0] > 180) & (px[..., 1] < 80) & (px[..., 2] > 180)
    assert mask.sum() >= 4, "marker not visible"
    rows, cols = np.nonzero(mask)
    return cols.mean() + 0.5, rows.mean() + 0.5


# per camera, a world direction that must point up in the image
UP = {
    "corner2": (0.0, 0.0, 0.2),
    "corner3": (0.0, 0.0, 0.2),
    "topview": (0.0, 0.2, 0.0),
    "workspace": (0.0, 0.0, 0.2),
}


@pytest.mark.integration
@pytest.mark.parametrize("camera", sorted(UP))
def test_marker_is_drawn_where_the_camera_model_projects_it(camera: str) -> None:
    env = E.MetaWorldEnv(
        "reach",
        camera=camera,
        width=96,
        height=96,
        goal_marker_size=0.05,
        goal_marker_rgba=(1.0, 0.0, 1.0, 1.0),
    )
    env.reset(seed=4)
    data = env.data
    img = env.renderer.render(data)
    goal = data.site_xpos[env._marker_site].copy()
    col, row = _marker_centroid(img)
    pcol, prow = env.renderer.project(data, goal)
    assert abs(col - pcol) < 3 and abs(row - prow) < 3

    # the projection agrees with the image, and it puts the world's up at the image's top, so
    # the image is upright (an upside-down image fails one of the two checks)
    _, row_above = env.renderer.project(data, goal + np.array(UP[camera]))
    assert row_above < prow - 3


def test_table_is_below_the_sky_in_corner_views() -> None:
    """The grey backdrop fills the top rows, the table and floor the bottom rows."""
    env = E.MetaWorldEnv("drawer-close", camera="corner2")
    img = env.reset(seed=0)[0]["image"].astype(float)
    top, bottom = img[:8].reshape(-1, 3), img[-8:].reshape(-1, 3)
    # the backdrop is a uniform grey; the bottom has texture (wood, floor tiles, robot base)
    assert top.std(0).mean() < 8 < bottom.std(0).mean()
