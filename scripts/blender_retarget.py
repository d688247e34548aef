"""Run the retarget, batch (or any other) command inside Blender.

    blender -b -P scripts/blender_retarget.py -- retarget --user USER.json --avatar FILE \\
        --take TAKE --out OUT.blend [--report REPORT.json]
    blender -b -P scripts/blender_retarget.py -- batch --user USER.json --avatars FILE... \\
        --takes TAKE... --out DIR [--workers N]

Everything after ``--`` is the command line of ``python -m selfcontact_retarget``; Blender exits
with the command's status.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from selfcontact_retarget.cli import main

argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
sys.exit(main(argv))
