"""``python -m covio.pretrained pack CHECKPOINT OUT.covz``."""

import sys

from covio.pretrained import _main

sys.exit(_main(sys.argv[1:]))
