"""Signed separations from Newton's contact list (kernels/contact.py), against the posed proxy's geometry."""

from __future__ import annotations

import numpy as np
import pytest

import warpick
from warpick.scene import Scene


@pytest.fixture(scope="module")
def sunk():
    """Two worlds with one hex prism lying flat: world 0's sunk 3 mm into the tray floor, world 1's 1 mm above it."""
    part = next(p for p in warpick.bundled_parts() if p.name == "hex_prism")
    scene = Scene([part], part_count=1, worlds=2)
    low = float(scene.proxy_points[0][:, 2].min())  # the proxy's lowest point in the part frame [m]
    q = scene.state.body_q.numpy()
    q[scene.part_bodies[0, 0]] = [0.0, 0.0, -low - 0.003, 0, 0, 0, 1]
    q[scene.part_bodies[1, 0]] = [0.0, 0.0, -low + 0.001, 0, 0, 0, 1]
    scene.state.body_q.assign(scene.wp.array(q, dtype=scene.wp.transform, device=scene.device))
    scene.pipeline.collide(scene.state, scene.contacts)
    return scene


def test_deep_contacts_finds_the_overlap_of_the_sunk_part_only(sunk):
    from warpick.kernels.contact import deep_contacts

    scene, wp = sunk, sunk.wp
    c = scene.contacts
    shapes = wp.zeros((64, 2), dtype=wp.int32)
    separation = wp.zeros(64, dtype=float)
    tag = wp.zeros(64, dtype=wp.int32)
    count = wp.zeros(1, dtype=wp.int32)
    world_tag = wp.array([7, 9], dtype=wp.int32)
    wp.launch(deep_contacts, dim=c.rigid_contact_max,
              inputs=[c.rigid_contact_count, c.rigid_contact_shape0, c.rigid_contact_shape1, c.rigid_contact_point0,
                      c.rigid_contact_point1, c.rigid_contact_normal, c.rigid_contact_margin0, c.rigid_contact_margin1,
                      scene.model.shape_body, scene.state.body_q, scene.model.shape_world, world_tag, 0.002],
              outputs=[shapes, separation, tag, count])
    n = int(count.numpy()[0])
    assert 1 <= n <= 64
    body = scene.model.shape_body.numpy()[shapes.numpy()[:n]]
    # Each record pairs the sunk part's box with the (static) tray, 3 mm deep, tagged with world 0's tag.
    assert (np.sort(body, axis=1)[:, 0] == -1).all()
    assert (np.sort(body, axis=1)[:, 1] == scene.part_bodies[0, 0]).all()
    np.testing.assert_allclose(separation.numpy()[:n], -0.003, atol=1e-4)
    assert (tag.numpy()[:n] == 7).all()


def test_world_separations_match_the_posed_proxy(sunk):
    """A step's running minimum per world: the sunk part's 3 mm, the hovering part's 1 mm gap."""
    scene = sunk
    scene.reset_separations(worlds=True)
    scene.step()  # separations are found before the solve, where the parts were put
    np.testing.assert_allclose(scene.world_part_sep.numpy(), [-0.003, 0.001], atol=1e-4)
