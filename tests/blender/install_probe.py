"""Install a built extension zip into a throwaway Blender user folder and record what happens.

Run by tests/blender/test_extension_install.py in a fresh, isolated interpreter (``python -I``,
so neither the repo nor the current folder is on sys.path and the add-on can only come from the
installed extension), with BLENDER_USER_RESOURCES pointing at a scratch folder; it must be set
before bpy is imported, which is why this runs in its own process.

    python -I install_probe.py EXTENSION.zip RESULT.json [MODULE_TO_IMPORT]

It writes facts to RESULT.json and asserts nothing; the test asserts on them.
"""

import importlib
import json
import os
import sys
import traceback
from typing import Any

REPO_MODULE = "user_default"
ADDON_MODULE = f"bl_ext.{REPO_MODULE}.selfcontact_retarget"


def registration_state(bpy: Any) -> dict[str, Any]:
    return {
        "enabled": ADDON_MODULE in bpy.context.preferences.addons,
        "panel": hasattr(bpy.types, "SELFCONTACT_PT_main"),
        "operator": hasattr(bpy.types, "SELFCONTACT_OT_clear_avatar_profile"),
        "object_property": "selfcontact" in bpy.types.Object.bl_rna.properties,
        "scene_property": "selfcontact" in bpy.types.Scene.bl_rna.properties,
    }


def exercise_operator(bpy: Any, name: str) -> dict[str, Any]:
    """Attach a profile to a new armature and clear it with the installed operator."""
    obj = bpy.data.objects.new(name, bpy.data.armatures.new(name))
    bpy.context.scene.collection.objects.link(obj)
    obj.selfcontact.avatar_profile_json = '{"probe": true}'
    result = bpy.ops.selfcontact.clear_avatar_profile(armature_name=name)
    return {"result": sorted(result), "profile_after": obj.selfcontact.avatar_profile_json}


def main() -> int:
    zip_path, result_path = sys.argv[1], sys.argv[2]
    extra_module = sys.argv[3] if len(sys.argv) > 3 else None
    facts: dict[str, Any] = {"user_resources": os.environ.get("BLENDER_USER_RESOURCES")}
    try:
        import bpy

        facts["blender"] = bpy.app.version_string
        facts["before_install"] = registration_state(bpy)
        install = bpy.ops.extensions.package_install_files(
            filepath=zip_path, repo=REPO_MODULE, enable_on_install=True
        )
        facts["install"] = sorted(install)
        (repo,) = [r for r in bpy.context.preferences.extensions.repos if r.module == REPO_MODULE]
        facts["extension_dir"] = os.path.join(repo.directory, "selfcontact_retarget")
        package = sys.modules.get(ADDON_MODULE)
        facts["module_file"] = getattr(package, "__file__", None)
        facts["version"] = getattr(package, "__version__", None)

        cycles = []
        for cycle in range(2):
            if cycle > 0:
                facts.setdefault("reenable", []).append(
                    sorted(bpy.ops.preferences.addon_enable(module=ADDON_MODULE))
                )
            state = {"enabled_state": registration_state(bpy)}
            if extra_module and cycle == 0:
                # While enabled, the extension's bundled wheels are unpacked and on sys.path.
                importlib.invalidate_caches()
                module = importlib.import_module(extra_module)
                facts["extra_module"] = {
                    "file": module.__file__,
                    "value": getattr(module, "VALUE", None),
                }
            state["operator_run"] = exercise_operator(bpy, f"ProbeRig{cycle}")
            state["disable"] = sorted(bpy.ops.preferences.addon_disable(module=ADDON_MODULE))
            state["disabled_state"] = registration_state(bpy)
            cycles.append(state)
        facts["cycles"] = cycles

        facts["top_level_package_imported"] = sorted(
            name
            for name in sys.modules
            if name == "selfcontact_retarget" or name.startswith("selfcontact_retarget.")
        )
    except Exception:
        facts["error"] = traceback.format_exc()
    with open(result_path, "w", encoding="utf-8") as fh:
        json.dump(facts, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
