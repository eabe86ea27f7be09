"""``python -m sb3_dsr.experiments.report``: see :mod:`sb3_dsr.experiments.report`."""

import sys

from sb3_dsr.experiments.report.document import main

if __name__ == "__main__":
    sys.exit(main())
