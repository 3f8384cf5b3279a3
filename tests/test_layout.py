import pytest

from egr_ms import layout


def test_action_slices_tile_the_action_vector():
    covered = sorted(i for s in layout.ACTION_SLICES.values() for i in range(s.start, s.stop))
    assert covered == list(range(layout.ACTION_DIM))


def test_relevant_dims_match_the_paper():
    assert layout.relevant_dims("NAV") == [0, 1, 2]
    man = layout.relevant_dims("MAN")
    assert layout.TORSO.start in man and layout.LEFT_ARM.start in man and layout.RIGHT_ARM.stop - 1 in man
    assert not set(man) & {layout.LEFT_GRIPPER.start, layout.RIGHT_GRIPPER.start, *range(3)}


def test_unknown_skill_names_the_choices():
    with pytest.raises(ValueError, match="unknown skill type 'FLY'; choose from NAV, MAN"):
        layout.relevant_dims("FLY")
