"""A rig whose mapped deform bones constraints drive from bones of no control rig this knows:
a retarget is refused before solving, saying why (keys on them would not move the mesh), and
nothing is written; a rig whose deform bones take keys is not refused."""

import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.blender.avatar_ops import (  # noqa: E402
    calibrate_armature,
    open_avatar_file,
)
from selfcontact_retarget.blender.batch import retarget_file  # noqa: E402
from selfcontact_retarget.blender.control_rig import (  # noqa: E402
    check_keys_move_the_mesh,
    control_rig_solver,
)
from selfcontact_retarget.blender.rig_mapping import detect_armature_mapping  # noqa: E402
from selfcontact_retarget.core.formats.profiles import save_profile  # noqa: E402
from selfcontact_retarget.core.formats.take import write_take  # noqa: E402
from selfcontact_retarget.core.model.control_rigs import ControlRigError  # noqa: E402

from .bake_support import RIG, WOMAN, performance  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]


def test_a_rig_whose_deform_bones_take_keys_is_not_refused():
    open_avatar_file(WOMAN)
    armature = bpy.data.objects[RIG]
    check_keys_move_the_mesh(armature, detect_armature_mapping(armature).bone_map)
    profile = calibrate_armature(armature)[0].profile
    assert control_rig_solver(armature, profile) is None


def test_deform_bones_driven_by_an_unknown_rig_are_refused_before_solving(tmp_path):
    open_avatar_file(WOMAN)
    armature = bpy.data.objects[RIG]
    calibrate_armature(armature)
    # a helper bone the hands copy, as a hand-made control rig would
    for side in ("l", "r"):
        c = armature.pose.bones[f"hand_{side}"].constraints.new("COPY_TRANSFORMS")
        c.target, c.subtarget = armature, f"lowerarm_{side}"
    with pytest.raises(ControlRigError, match="hand_l") as error:
        check_keys_move_the_mesh(armature, detect_armature_mapping(armature).bone_map)
    assert "copy_transforms of 'lowerarm_l'" in str(error.value)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "driven.blend"))

    user, take = performance(90, 10)
    save_profile(user, tmp_path / "user.json")
    write_take(tmp_path / "t.take", take.header, take.frames())
    with pytest.raises(ControlRigError, match="would not move the mesh"):
        retarget_file(tmp_path / "user.json", str(tmp_path / "driven.blend"),
                      tmp_path / "t.take", tmp_path / "out.blend")
    assert not (tmp_path / "out.blend").exists()
