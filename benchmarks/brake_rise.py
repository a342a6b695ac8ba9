"""How fast the brake reaches full braking behind a dead time: from the end of the dead time to 90 % of D g.

The measurement lives in ``tests/support/brake_rise.py``, shared with the tests that check its
figures; this script prints it (options: ``--help``).
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.support.brake_rise import main  # noqa: E402

if __name__ == "__main__":
    main()
