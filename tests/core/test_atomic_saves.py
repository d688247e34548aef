"""Profile (and device document) saves are atomic under a unique temporary name, synced before
the rename: savers on threads and in processes racing for one file never fail, the file always
holds one whole profile, and no temporary file is left behind."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

import selfcontact_retarget.core.formats.files as files
from selfcontact_retarget.core.formats.profiles import load_user_profile, save_profile
from selfcontact_retarget.devices.roles import RoleMap, load_role_map, save_role_map

from .profile_samples import sample_user

ROOT = Path(__file__).resolve().parents[2]


def test_concurrent_savers_on_threads_never_fail(tmp_path) -> None:
    path = tmp_path / "user.json"
    profile = sample_user()
    failures: list[BaseException] = []

    def saver() -> None:
        for _ in range(25):
            try:
                save_profile(profile, path)
            except BaseException as exc:  # counting every failure is the test
                failures.append(exc)

    threads = [threading.Thread(target=saver) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert failures == []
    assert load_user_profile(path).name == profile.name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["user.json"]


SAVER = """
import sys
from pathlib import Path
from selfcontact_retarget.core.formats.files import write_text_atomically
text = Path(sys.argv[1]).read_text(encoding="utf-8")
for _ in range(40):
    write_text_atomically(sys.argv[2], text)
"""


def test_concurrent_savers_in_processes_never_fail(tmp_path) -> None:
    # the processes run save_profile's own write (the profile's text, dumped once here), so
    # they race from the first write instead of after importing numpy one by one
    source = tmp_path / "source.json"
    save_profile(sample_user(), source)
    target = tmp_path / "user.json"
    procs = [subprocess.Popen([sys.executable, "-c", SAVER, str(source), str(target)], cwd=ROOT,
                              stderr=subprocess.PIPE, text=True) for _ in range(4)]
    errors = [p.communicate(timeout=120)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0, 0], errors
    assert load_user_profile(target).name == "ada"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["source.json", "user.json"]


def test_the_new_file_is_synced_before_it_is_renamed_over_the_old(tmp_path,
                                                                 monkeypatch) -> None:
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append("fsync"), real_fsync(fd))[1])
    monkeypatch.setattr(os, "replace",
                        lambda a, b: (events.append(f"replace {Path(b).name}"),
                                      real_replace(a, b))[1])
    save_profile(sample_user(), tmp_path / "user.json")
    save_role_map(RoleMap({"LHR-1": "hand_l"}), tmp_path / "roles.json")
    assert events[:2] == ["fsync", "replace user.json"]
    assert "replace roles.json" in events
    assert events[events.index("replace roles.json") - 1] == "fsync" or \
        events[events.index("replace roles.json") - 2] == "fsync"
    assert load_role_map(tmp_path / "roles.json").roles == {"LHR-1": "hand_l"}


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch) -> None:
    path = tmp_path / "user.json"
    save_profile(sample_user(), path)
    before = path.read_bytes()

    def no_space(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", no_space)
    with pytest.raises(OSError, match="No space"):
        files.write_text_atomically(path, "{}")
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["user.json"]
