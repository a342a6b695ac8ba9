"""Brakes with delay: collisions, impact speed, gap and slip error against the brake lag.

The measurement lives in ``tests/support/brake_delay.py``, shared with the tests that check its
figures; this script prints it (options: ``--help``).
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.support.brake_delay import main  # noqa: E402

if __name__ == "__main__":
    main()
