"""Pieces of the demo: the key contact frames and the contact sheet's layout; the demo command
is registered (the whole demo runs from scripts/demo, a few minutes, outside the suite)."""

from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("bpy")

from selfcontact_retarget.blender.demo import _make_label, contact_key_frames, tile_images
from selfcontact_retarget.blender.demo_closeups import (
    CLOSEUP_SCALE,
    LABEL_SIZE,
    fit_label,
    label_card,
)
from selfcontact_retarget.cli import COMMANDS


def test_key_frames_are_the_middle_of_each_hold_and_simultaneous_contacts_merge():
    contacts = [SimpleNamespace(name="clap", start_time=1.0, end_time=2.0),
                SimpleNamespace(name="hands_on_hips_l", start_time=5.0, end_time=6.0),
                SimpleNamespace(name="hands_on_hips_r", start_time=5.0, end_time=6.0),
                SimpleNamespace(name="chin", start_time=3.0, end_time=3.5)]
    keys = contact_key_frames(contacts, first_time=0.5, frame_start=1.0, fps=90.0)
    assert [k.name for k in keys] == ["clap", "chin", "hands_on_hips"]
    assert [k.time for k in keys] == [1.5, 3.25, 5.5]
    assert keys[0].frame == pytest.approx(1.0 + 90.0)


def test_tiles_fill_the_sheet_row_by_row_from_the_top():
    tiles = [np.full((2, 3, 4), float(k), dtype=np.float32) for k in range(5)]
    sheet = tile_images(tiles, columns=2, background=-1.0)
    assert sheet.shape == (6, 6, 4)
    # images are stored bottom row first: the first tile is in the top rows (the last ones)
    assert np.all(sheet[4:6, 0:3] == 0) and np.all(sheet[4:6, 3:6] == 1)
    assert np.all(sheet[0:2, 0:3] == 4) and np.all(sheet[0:2, 3:6] == -1)
    with pytest.raises(ValueError, match="expected"):
        tile_images([tiles[0], np.zeros((3, 3, 4), dtype=np.float32)], columns=2)


def test_the_demo_command_is_registered():
    assert "demo" in {c.name for c in COMMANDS}


def test_a_close_up_label_fits_inside_the_frame_and_a_short_one_keeps_its_size():
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    label = _make_label(0.0, 1.0, 0.12)
    long_text = ("female_average_game_engine\n"
                 "elbow to opposite knee: skin 177 mm in (copy 177), and more words than fit")
    fit_label(label, long_text, LABEL_SIZE, 0.9 * CLOSEUP_SCALE)
    assert label.data.body == long_text
    assert label.dimensions.x == pytest.approx(0.9 * CLOSEUP_SCALE, rel=0.02)
    assert label.data.size < LABEL_SIZE
    fit_label(label, "child", LABEL_SIZE, 0.9 * CLOSEUP_SCALE)
    assert label.data.size == pytest.approx(LABEL_SIZE)
    assert 0.0 < label.dimensions.x < 0.9 * CLOSEUP_SCALE


def test_the_label_card_lies_behind_the_text_and_covers_it():
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    label = _make_label(0.3, 1.2, 0.12)
    fit_label(label, "child_game_engine\nhands on hips l: skin 61 mm in (copy 65)", LABEL_SIZE,
              0.9 * CLOSEUP_SCALE)
    card = label_card(label)
    glyphs = label.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
    text = np.array([tuple(label.matrix_world @ v.co) for v in glyphs.vertices])
    assert len(text) > 100
    corners = np.array([tuple(card.matrix_world @ v.co) for v in card.data.vertices])
    # the text faces the camera (world -y); the card is behind it, toward the body
    assert np.all(corners[:, 1] > text[:, 1].max())
    assert corners[:, 0].min() < text[:, 0].min() and corners[:, 0].max() > text[:, 0].max()
    assert corners[:, 2].min() < text[:, 2].min() and corners[:, 2].max() > text[:, 2].max()
