"""Friction cases: CCRs 50 km/h on each road, the controller believing the

The measurement lives in ``tests/support/friction_cases.py``, shared with the tests that check its
figures; this script prints it (options: ``--help``).
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.support.friction_cases import main  # noqa: E402

if __name__ == "__main__":
    main()
