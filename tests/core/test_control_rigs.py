"""Which mapped bones constraints drive (keys on them would not move the mesh), and the
refusal's message."""

from selfcontact_retarget.core.model.control_rigs import (
    BoneConstraint,
    ControlRigError,
    control_rig_kind,
    driven_mapped_bones,
    refusal,
)

BONE_MAP = {"upperarm_l": "DEF-upper_arm.L", "forearm_l": "DEF-forearm.L", "hand_l": "DEF-hand.L",
            "head": "DEF-spine.006"}


def test_only_active_driving_constraints_on_mapped_bones_count():
    constraints = [
        BoneConstraint("DEF-upper_arm.L", "COPY_TRANSFORMS", "upper_arm_tweak.L"),
        BoneConstraint("DEF-forearm.L", "LIMIT_ROTATION"),            # bounds keys only
        BoneConstraint("DEF-hand.L", "COPY_ROTATION", "x", active=False),  # muted
        BoneConstraint("DEF-spine.006", "COPY_TRANSFORMS", "ORG-spine.006", influence=0.0),
        BoneConstraint("MCH-elsewhere", "IK", "hand_ik.L"),           # not mapped
    ]
    assert driven_mapped_bones(BONE_MAP, constraints) == ("DEF-upper_arm.L",)
    assert driven_mapped_bones(BONE_MAP, constraints[1:]) == ()


def test_the_refusal_names_the_bones_what_drives_them_and_the_rig():
    constraints = [BoneConstraint(b, "COPY_TRANSFORMS", f"ORG-{b[4:]}") for b in BONE_MAP.values()]
    driven = driven_mapped_bones(BONE_MAP, constraints)
    kind = control_rig_kind(["DEF-a", "ORG-a", "MCH-a", "torso", "root"])
    error = refusal("Human.rigify", driven, kind, constraints)
    assert isinstance(error, ControlRigError) and isinstance(error, ValueError)
    text = str(error)
    assert "4 of the mapped deform bones" in text and "Rigify" in text
    assert "DEF-hand.L (copy_transforms of 'ORG-hand.L')" in text
    assert control_rig_kind(["pelvis", "spine_01"]) is None
