import pytest

from mdssb.teeth import GROUPS, MOVEMENTS, all_teeth, tooth


@pytest.mark.parametrize(
    ("code", "group", "jaw"),
    [(11, "incisor", "upper"), (22, "incisor", "upper"), (33, "canine", "lower"),
     (44, "premolar", "lower"), (15, "premolar", "upper"), (36, "molar", "lower"),
     (28, "molar", "upper"), (54, "molar", "upper"), (73, "canine", "lower"),
     (81, "incisor", "lower"), ("46", "molar", "lower")],
)
def test_group_and_jaw(code, group, jaw):
    t = tooth(code)
    assert (t.group, t.jaw) == (group, jaw)


def test_deciduous_quadrants_hold_five_teeth():
    assert not tooth(51).permanent
    with pytest.raises(ValueError, match="positions 1-5"):
        tooth(56)


@pytest.mark.parametrize("bad", [19, "09", 91, "ab", 0, 100, "1", -11, 1.5, True, None, [11]])
def test_invalid_codes_are_rejected_with_the_field_named(bad):
    with pytest.raises(ValueError, match="tooth"):
        tooth(bad)


def test_table_one_movements():
    assert tooth(11).movement == "twist" and tooth(21).movement == "twist"
    assert tooth(12).movement == "rock"
    assert tooth(13).movement == "rock+twist"
    for code in (16, 17, 26, 27, 36, 37, 46, 47):
        assert tooth(code).movement == "rock", code
    assert tooth(46).direction == "mostly lingual"
    assert all(t.movement in MOVEMENTS for t in all_teeth())
    assert all(t.in_table for t in all_teeth(permanent=True) if t.position < 8)


def test_every_code_is_listed_once_in_fdi_order():
    teeth = all_teeth()
    assert len(teeth) == 32 + 20
    codes = [t.fdi for t in teeth]
    assert codes == sorted(codes) and len(set(codes)) == len(codes)
    assert {t.group for t in teeth} == set(GROUPS)
    assert tooth(21).to_dict()["name"] == "upper left central incisor"
