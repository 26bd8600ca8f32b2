"""python tools/ladder_criteria.py: the command dpgs_ti.cli.ladder_criteria (its flags and help), from a
checkout with or without an install."""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from dpgs_ti.cli.ladder_criteria import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
