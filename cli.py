#!/usr/bin/env python3
"""Run sogt from a checkout without installing it: ./cli.py --help."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from sogt.cli import main  # noqa: E402

if __name__ == "__main__":
    main()
