"""``python -m selfcontact_retarget``: the command line."""

import sys

from .cli import main

sys.exit(main())
