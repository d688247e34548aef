"""A generated Rigify rig, whose deform bones its controls drive through constraints: a
retarget is refused before solving, saying why (keys on the DEF bones would not move the mesh),
and nothing is written; a rig whose deform bones take keys is not refused."""

import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.blender.avatar_ops import (  # noqa: E402
    calibrate_armature,
    open_avatar_file,
)
from selfcontact_retarget.blender.batch import retarget_file  # noqa: E402
from selfcontact_retarget.blender.control_rig import check_keys_move_the_mesh  # noqa: E402
from selfcontact_retarget.blender.rig_mapping import detect_armature_mapping  # noqa: E402
from selfcontact_retarget.core.control_rigs import ControlRigError  # noqa: E402
from selfcontact_retarget.core.profiles import save_profile  # noqa: E402
from selfcontact_retarget.core.take import write_take  # noqa: E402

from .bake_support import AVATARS, RIG, WOMAN, performance  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]

RIGIFY = AVATARS / "mpfb_female_average_rigify.blend"


def test_a_rig_whose_deform_bones_take_keys_is_not_refused():
    open_avatar_file(WOMAN)
    armature = bpy.data.objects[RIG]
    check_keys_move_the_mesh(armature, detect_armature_mapping(armature).bone_map)


def test_retargeting_onto_rigify_is_refused_before_solving(tmp_path):
    open_avatar_file(RIGIFY)
    armature = bpy.data.objects["Human.rigify"]
    mapping = detect_armature_mapping(armature)
    assert mapping.preset == "rigify" and mapping.complete
    with pytest.raises(ControlRigError, match="Rigify") as error:
        check_keys_move_the_mesh(armature, mapping.bone_map)
    assert "DEF-upper_arm.L" in str(error.value) or "DEF-forearm.L" in str(error.value)

    user, take = performance(90, 10)
    save_profile(user, tmp_path / "user.json")
    write_take(tmp_path / "t.take", take.header, take.frames())
    calibrate_armature(armature)  # a stored profile: the refusal is not about calibration
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "rigify.blend"))
    with pytest.raises(ControlRigError, match="would not move the mesh"):
        retarget_file(tmp_path / "user.json", str(tmp_path / "rigify.blend"),
                      tmp_path / "t.take", tmp_path / "out.blend")
    assert not (tmp_path / "out.blend").exists()
