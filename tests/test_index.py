"""The part table of heritage3d.index: fragments, instances and views on known clouds."""
import numpy as np
import pytest

from heritage3d.core.errors import InputError
from heritage3d.index import IndexConfig, LabelledCloud, assign_parts, instances, part_table
from heritage3d.core.labels import BODY, load_schema

SPACING = 0.01  # grid step of the test clouds (m); the voxel of assign_parts


def block(lo, hi, step=SPACING):
    """Points (N, 3) on a regular grid filling the box lo..hi (m)."""
    axes = [np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def scene():
    """A body slab 1.0 x 0.2 x 0.02 m (diagonal ~1.02 m) carrying, on top:
    left_hand, 2 000 points at x 0.00..0.19, touching right_hand (x 0.20..0.39);
    left_leg in two pieces 2.5 cm apart (x 0.50..0.64 and 0.665..0.805);
    a 40-point right_leg fragment on the first left_leg piece, and a 45-point face
    fragment alone 0.3 m above the slab (both above min_part_points, below 0.5 % of
    the 11 085 points). Returns xyz (N, 3), label (N,)."""
    s = load_schema()
    pieces = [(block((0, 0, 0), (0.99, 0.19, 0.01)), BODY),
              (block((0.00, 0, 0.03), (0.19, 0.19, 0.07)), s["left_hand"].id),
              (block((0.20, 0, 0.03), (0.39, 0.19, 0.07)), s["right_hand"].id),
              (block((0.50, 0, 0.03), (0.64, 0.19, 0.07)), s["left_leg"].id),
              (block((0.665, 0, 0.03), (0.805, 0.19, 0.07)), s["left_leg"].id),
              (block((0.55, 0.05, 0.08), (0.58, 0.09, 0.09)), s["right_leg"].id),
              (block((0.5, 0.1, 0.37), (0.52, 0.12, 0.41)), s["face"].id)]
    xyz = np.concatenate([p for p, _ in pieces])
    label = np.concatenate([np.full(len(p), lab) for p, lab in pieces]).astype(np.uint8)
    return xyz, label


def conf(**kw):
    """Points touch within 1.5 cm; pieces within 3 % of the ~1.09 m diagonal (3.3 cm) join."""
    return IndexConfig.from_dict({"instance_radius": 1.5, "instance_gap": 0.03, **kw})


def test_fragments_join_their_neighbour_or_the_body_and_gaps_join_instances():
    """Fragments < 0.5 % of the 11 085 points (the default share): the right_leg
    fragment on left_leg becomes left_leg, the lone face fragment becomes body; the two
    left_leg pieces 2.5 cm apart are one instance; the touching hands stay two
    instances of their own labels."""
    s = load_schema()
    xyz, label = scene()
    new, part, rows = assign_parts(xyz, label, s, conf(), SPACING)
    names = {name for _, _, name in rows}
    assert names == {"body", "left_hand", "right_hand", "left_leg"}, rows
    was = lambda name: label == s[name].id  # noqa: E731
    assert (new[was("right_leg")] == s["left_leg"].id).all()
    assert (new[was("face")] == BODY).all()
    assert (new[was("left_hand")] == s["left_hand"].id).all() and (new[was("right_hand")] == s["right_hand"].id).all()
    leg = [pid for pid, _, name in rows if name == "left_leg"][0]
    assert (part == leg).sum() == was("left_leg").sum() + was("right_leg").sum()
    smallest = min((part == pid).sum() for pid, _, _ in rows[1:])
    assert smallest >= 0.005 * len(xyz) and len(xyz) == 11085


def test_a_gap_wider_than_the_setting_keeps_two_instances():
    """instance_gap 1.5 % of the diagonal (1.6 cm) < the 2.5 cm between the leg pieces:
    two left_leg instances, named left_leg and left_leg_2, the larger first."""
    s = load_schema()
    xyz, label = scene()
    _, part, rows = assign_parts(xyz, label, s, conf(instance_gap=0.015), SPACING)
    legs = [(pid, name) for pid, lab, name in rows if lab == s["left_leg"].id]
    assert [n for _, n in legs] == ["left_leg", "left_leg_2"]
    assert (part == legs[0][0]).sum() >= (part == legs[1][0]).sum() > 0


def test_min_part_share_is_the_stated_share():
    """A share of 10 % of the 11 085 points: the hands (2 000 points each, 18 %) and
    the joined leg pieces (3 000, 27 %) stay; at 20 % the hands are fragments whose
    surroundings are mostly body, and become body."""
    s = load_schema()
    xyz, label = scene()
    n = len(xyz)
    _, part, rows = assign_parts(xyz, label, s, conf(min_part_share=0.10), SPACING)
    assert {name for _, _, name in rows} == {"body", "left_hand", "right_hand", "left_leg"}
    new, part, rows = assign_parts(xyz, label, s, conf(min_part_share=0.20), SPACING)
    kept = {name for _, _, name in rows}
    assert "left_hand" not in kept and "right_hand" not in kept
    for pid, _, _ in rows[1:]:
        assert (part == pid).sum() >= 0.20 * n


def test_instances_join_within_the_gap_only():
    """Three 1 cm-grid squares with edges 3 cm and 8 cm apart: touch 1.5 cm joins
    none, gap 5 cm joins the first two only."""
    a = block((0, 0, 0), (0.1, 0.1, 0))
    xyz = np.concatenate([a, a + [0.13, 0, 0], a + [0.31, 0, 0]])
    assert len(np.unique(instances(xyz, 0.015, 0.0))) == 3
    comp = instances(xyz, 0.015, 0.05)
    assert len(np.unique(comp)) == 2
    assert (comp[: 2 * len(a)] == 0).all() and (comp[2 * len(a):] == 1).all()


def test_views_are_the_union_of_the_points_views():
    """Part views = the distinct views in the union of its points' support bit sets:
    points supported by views {0, 2} and {2, 9} give 3."""
    s = load_schema()
    xyz = block((0, 0, 0), (0.1, 0.1, 0))
    n = len(xyz)
    support = np.zeros((n, 2), np.uint8)
    bits = np.zeros((n, 16), bool)
    bits[: n // 2, [0, 2]] = True
    bits[n // 2:, [2, 9]] = True
    support[:] = np.packbits(bits, axis=1)
    part = np.ones(n, np.int32)
    cloud = LabelledCloud(xyz, np.zeros_like(xyz, np.float32), np.zeros((n, 3), np.uint8), np.full(n, s["face"].id),
                          np.ones(n, np.float32), support, SPACING)
    table = part_table(cloud, part, [(0, BODY, "body"), (1, s["face"].id, "face")], s, {})
    assert [r["views"] for r in table] == [3]


def test_bad_settings_are_one_line_errors():
    with pytest.raises(InputError, match="min_part_share"):
        conf(min_part_share=1.5)
    with pytest.raises(InputError, match="instance_gap"):
        conf(instance_gap=-1)
