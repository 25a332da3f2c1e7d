import numpy as np
import pytest

from heritage3d.core.errors import InputError
from heritage3d.core.labels import BACKGROUND, BODY, load_schema, schema_from_dict


def test_default_schema():
    s = load_schema()
    assert [(p.id, p.name) for p in s.parts] == [(1, "face"), (2, "left_hand"), (3, "right_hand"),
                                                 (4, "left_leg"), (5, "right_leg"), (7, "plinth")]
    assert s.body.id == BODY and s.statue.name == "statue" and s.statue.id not in s.part_ids
    m = s.mirror_map()
    assert m[2] == 3 and m[3] == 2 and m[4] == 5 and m[5] == 4 and m[1] == 1 and m[BODY] == BODY
    pal = s.palette()
    assert pal.shape == (256, 3) and tuple(pal[1]) == s["face"].color and tuple(pal[BACKGROUND]) == (0, 0, 0)
    assert [c["name"] for c in s.categories()][-1] == "statue"


def test_plinth_is_a_part_outside_the_statue_mask(tmp_path):
    s = load_schema()
    assert s.outside_ids == [s["plinth"].id]
    labels = np.array([[BACKGROUND, BODY, s["face"].id, s["plinth"].id]], np.uint8)
    assert s.statue_mask(labels).tolist() == [[False, True, True, False]]
    # the schema option merges it back, and survives a checkpoint's to_dict round trip
    assert schema_from_dict(s.to_dict()).outside_ids == s.outside_ids
    merged = s.to_dict()
    merged["parts"][-1]["in_statue"] = True
    assert schema_from_dict(merged).statue_mask(labels).tolist() == [[False, True, True, True]]


def test_custom_schema(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text("parts:\n  - {id: 1, name: head}\n  - {id: 7, name: left_arm, mirror: right_arm}\n"
                 "  - {id: 8, name: right_arm, mirror: left_arm}\n  - {id: 9, name: attribute}\n")
    s = load_schema(f)
    assert s.part_names == ["head", "left_arm", "right_arm", "attribute"]
    assert s.mirror_map()[7] == 8 and s.statue.id == 10 and s.body.id == 0


@pytest.mark.parametrize("text, msg", [
    ("parts: [{id: 1, name: a}, {id: 1, name: b}]", "unique"),
    ("parts: [{id: 255, name: a}]", "1..254"),
    ("parts: [{id: 1, name: a, mirror: zz}]", "unknown label"),
    ("parts: [{id: 1, name: a, mirror: b, in_statue: false}, {id: 2, name: b, mirror: a}]", "cannot mirror"),
    ("parts: [{name: a}]", "bad label entry"),
    ("nothing: 1", "parts"),
    ("parts: [", "not valid"),
])
def test_bad_schema_is_one_line_error(tmp_path, text, msg):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(InputError, match=msg) as e:
        load_schema(f)
    assert str(f) in str(e.value) and "\n" not in str(e.value)


def test_unknown_label_name():
    with pytest.raises(InputError, match="no label named 'tail'"):
        load_schema()["tail"]


def test_the_schema_has_one_file_and_it_is_package_data():
    """One copy of the schema: the package's (an installed wheel has it), nothing else in
    the checkout that could drift from it."""
    import subprocess
    from pathlib import Path

    import heritage3d
    from heritage3d.core.labels import DEFAULT_SCHEMA

    pkg = Path(heritage3d.__file__).parent
    assert DEFAULT_SCHEMA == pkg / "core" / "labels.yaml" and DEFAULT_SCHEMA.is_file()
    root = pkg.parent
    tracked = subprocess.run(["git", "ls-files", "*labels.yaml"], cwd=root, capture_output=True, text=True)
    if tracked.returncode != 0:
        pytest.skip("not a git checkout")
    assert tracked.stdout.split() == ["heritage3d/core/labels.yaml"]
    pyproject = (root / "pyproject.toml").read_text()
    assert '"core/labels.yaml"' in pyproject  # shipped as package data
