"""The contact graph read from a contact buffer: a hand-made buffer of four contacts whose geometry
says what rests on what, what touches what, and what is only near."""

from __future__ import annotations

import numpy as np

from warpick.contact_graph import contact_graph


class _Buffer:
    """Newton's rigid-contact arrays as ``.numpy()``-able fields."""

    def __init__(self, **arrays):
        for name, value in arrays.items():
            setattr(self, f"rigid_contact_{name}", _Array(np.asarray(value)))


class _Array:
    def __init__(self, value):
        self.value = value

    def numpy(self):
        return self.value


def test_resting_touching_and_counts_follow_the_contacts_geometry():
    # Parts 0, 1, 2 (bodies 0-2, one shape each); shape 3 is the static tray (body -1).
    body_q = np.array([[0.0, 0.0, 0.0, 0, 0, 0, 1], [0.0, 0.0, 0.02, 0, 0, 0, 1], [0.03, 0.0, 0.0, 0, 0, 0, 1]])
    shape_body = np.array([0, 1, 2, -1])
    contacts = _Buffer(
        count=[4],
        shape0=[0, 2, 3, 1],
        shape1=[1, 0, 0, 2],
        # 1 on top of 0 (points meet at z = 1 cm), 2 beside 0 (meet at x = 2 cm), the tray under 0
        # (a static shape's point is in the world), 1 and 2 a centimetre apart.
        point0=[[0, 0, 0.01], [-0.01, 0, 0], [0, 0, -0.01], [0.01, 0, 0]],
        point1=[[0, 0, -0.01], [0.02, 0, 0], [0, 0, -0.01], [-0.01, 0, 0.02]],
        normal=[[0, 0, 1], [-1, 0, 0], [0, 0, 1], [1, 0, 0]],
        margin0=[0.0] * 4,
        margin1=[0.0] * 4,
    )
    resting, counts, touching = contact_graph(contacts, body_q, shape_body, np.array([[0, 1, 2]]))
    expected_resting = np.zeros((1, 3, 3), dtype=bool)
    expected_resting[0, 1, 0] = True  # a vertical normal with 1 above: 1 rests on 0
    assert (resting == expected_resting).all()
    expected_touching = np.zeros((1, 3, 3), dtype=bool)
    expected_touching[0, [1, 0, 2, 0], [0, 1, 0, 2]] = True  # side contact: touching, not support
    assert (touching == expected_touching).all()
    assert counts.tolist() == [[3, 2, 2]]  # every contact in the buffer counts, the far one and the tray's too
    # The same buffer seen with a tolerance above the 1 cm gap: 1 and 2 touch too (sideways).
    _, _, loose = contact_graph(contacts, body_q, shape_body, np.array([[0, 1, 2]]), tolerance_m=0.02)
    assert loose[0, 1, 2] and loose[0, 2, 1]


def test_an_empty_buffer_is_an_empty_graph():
    empty = _Buffer(count=[0], shape0=[], shape1=[], point0=np.zeros((0, 3)), point1=np.zeros((0, 3)),
                    normal=np.zeros((0, 3)), margin0=[], margin1=[])
    resting, counts, touching = contact_graph(empty, np.zeros((2, 7)), np.array([0, 1]), np.array([[0], [1]]))
    assert resting.shape == (2, 1, 1) and not resting.any() and not touching.any() and not counts.any()
