"""The kernels' shared compilation: their cache is keyed on every kernel module's source, so an
edit to a loop one kernel calls from another file never leaves a stale compiled kernel."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from selfcontact_retarget.core import compiled


def test_the_kernel_modules_are_the_ones_keyed() -> None:
    sources = compiled.kernel_sources()
    assert {"egocentric.py", "ik.py", "solver.py"} <= {p.name for p in sources}
    assert all(p.parent.name == "kernels" for p in sources)


def test_an_edit_to_any_kernel_module_changes_the_cache_folder(tmp_path) -> None:
    kernels = tmp_path / "kernels"
    kernels.mkdir()
    for name in ("egocentric.py", "ik.py"):
        (kernels / name).write_text(f"# {name}\n")
    (tmp_path / "solver.py").write_text("# solver.py\n")
    before = compiled.sources_digest(compiled.kernel_sources(kernels))
    (tmp_path / "solver.py").write_text("# edited, not a kernel module\n")
    assert compiled.sources_digest(compiled.kernel_sources(kernels)) == before
    (kernels / "ik.py").write_text("# ik.py, edited\n")
    assert compiled.sources_digest(compiled.kernel_sources(kernels)) != before


def test_the_cache_folder_follows_numba_cache_dir(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    folder = compiled.cache_folder()
    assert folder.parent == tmp_path
    assert folder.name == "kernels-" + compiled.sources_digest(compiled.kernel_sources())
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    if sys.platform.startswith("linux"):
        assert compiled.cache_folder().parent == tmp_path / "xdg" / "selfcontact_retarget"


@pytest.mark.skipif(not compiled.AVAILABLE, reason="numba is not installed")
def test_a_compiled_function_is_cached_in_the_keyed_folder_only(monkeypatch, tmp_path) -> None:
    from numba.core import config

    monkeypatch.setattr(compiled, "_CACHE_FOLDER", tmp_path / "cache")
    module_file = tmp_path / "probe_module.py"
    module_file.write_text(
        "from selfcontact_retarget.core.compiled import jit\n\n"
        "@jit\n"
        "def twice(x):\n"
        "    return 2.0 * x\n")
    spec = importlib.util.spec_from_file_location("probe_module", module_file)
    module = importlib.util.module_from_spec(spec)
    setting_before = config.CACHE_DIR
    spec.loader.exec_module(module)
    assert setting_before == config.CACHE_DIR, "other numba users in the process are moved"
    assert module.twice(np.float64(1.5)) == 3.0
    cached = list((tmp_path / "cache").rglob("*.nbi"))
    assert cached, "the compiled function left no cache index in the keyed folder"
    assert not (tmp_path / "__pycache__").exists()


@pytest.mark.skipif(not compiled.AVAILABLE, reason="numba is not installed")
def test_one_switch_runs_every_kernel_uncompiled_and_compiled_again() -> None:
    from selfcontact_retarget.core.kernels import ik as ik_kernels
    from selfcontact_retarget.core.kernels import solver as solver_kernels
    from selfcontact_retarget.core.kernels import surface as kernels

    try:
        compiled.use_kernels(False)
        assert not (compiled.running_compiled() or ik_kernels.compiled()
                    or solver_kernels.compiled())
        # the modules name the kernels' Python functions, which call one another's
        assert not hasattr(kernels.closest_points, "py_func")
        assert not hasattr(solver_kernels.pushed_out_kernel, "py_func")
    finally:
        compiled.use_kernels(True)
    assert compiled.running_compiled()
    assert hasattr(kernels.closest_points, "py_func")
    assert hasattr(solver_kernels.pushed_out_kernel, "py_func")


def test_asking_for_the_kernels_without_numba_raises(monkeypatch) -> None:
    monkeypatch.setattr(compiled, "AVAILABLE", False)
    with pytest.raises(RuntimeError, match="numba"):
        compiled.use_kernels(True)


_PROBE = """
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from selfcontact_retarget.core.kernels import pose
out = np.empty((2, 4))
pose.quat_kernel(np.broadcast_to(np.eye(3), (2, 3, 3)).copy(), out)
stats = pose.quat_kernel.stats
print(json.dumps({"hits": sum(stats.cache_hits.values()), "file": pose.__file__,
                  "misses": sum(stats.cache_misses.values()), "quat": out[0].tolist()}))
"""


@pytest.mark.skipif(not compiled.AVAILABLE, reason="numba is not installed")
def test_the_same_sources_installed_elsewhere_load_the_cached_kernels(tmp_path) -> None:
    """Two copies of the package in two folders (a new install location) share one cache:
    the second loads the kernel the first compiled, nothing is compiled again."""
    import json
    import os
    import shutil
    import subprocess

    package = Path(compiled.__file__).resolve().parents[1]
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    env.pop("PYTHONPATH", None)
    runs = []
    for where in ("first install", "second install"):
        root = tmp_path / where
        shutil.copytree(package, root / "selfcontact_retarget",
                        ignore=shutil.ignore_patterns("__pycache__"))
        done = subprocess.run([sys.executable, "-c", _PROBE, str(root)], env=env, timeout=300,
                              capture_output=True, text=True, check=True)
        runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
        assert Path(runs[-1]["file"]).is_relative_to(root)
    assert runs[0]["misses"] >= 1 and runs[0]["quat"] == [1.0, 0.0, 0.0, 0.0]
    assert runs[1] | {"file": ""} == {"hits": 1, "misses": 0, "file": "",
                                      "quat": [1.0, 0.0, 0.0, 0.0]}


@pytest.mark.skipif(not compiled.AVAILABLE, reason="numba is not installed")
def test_uncompiled_kernels_are_their_python_functions_wherever_named(monkeypatch,
                                                                      tmp_path) -> None:
    """Off, every name of a kernel in the package's modules (its own module's, another kernel
    module's alias) is its Python function, so that a kernel's calls run uncompiled too; on
    again, the compiled ones; a kernel decorated while off starts as its Python function."""
    from selfcontact_retarget.core.kernels import ik, ik_limbs, linalg, solver

    compiled_two_bone = ik_limbs.solve_two_bone_kernel
    try:
        compiled.use_kernels(False)
        assert not compiled.running_compiled()
        assert ik_limbs.solve_two_bone_kernel is compiled_two_bone.py_func
        assert ik.solve_two_bone_kernel is ik_limbs.solve_two_bone_kernel
        assert solver._solve_two_bone is ik_limbs.solve_two_bone_kernel
        assert not hasattr(linalg._matmul33, "py_func") and not hasattr(ik_limbs._matmul33,
                                                                          "py_func")
        monkeypatch.setattr(compiled, "_CACHE_FOLDER", tmp_path / "cache")
        late = compiled.jit(lambda x: 2.0 * x)
        assert not hasattr(late, "py_func") and late(1.5) == 3.0
    finally:
        compiled.use_kernels(True)
    assert compiled.running_compiled()
    assert ik_limbs.solve_two_bone_kernel is compiled_two_bone
    assert solver._solve_two_bone is compiled_two_bone
    assert hasattr(linalg._matmul33, "py_func") and hasattr(ik_limbs._matmul33, "py_func")
